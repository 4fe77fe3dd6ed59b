% conflicts.lp: conditions a chained behaviour tree cannot satisfy (design §5, §6).
%
% Input (facts, written by cobt/asp.py; both optional):
%   sample(A,S)        S = 1..M are the interior samples of segment A (boundary A-1 to A), in
%                      time order.
%   inside(A,S,V,X)    V has the known value X at interior sample S of segment A; none = unknown.
% Used (from conditions.lp):
%   boundary/1, variable/1, action/1, start/2, next/2, last/1, value/3, changed/2, eff/3,
%   entails/3, task_goal/2
% Output:
%   livelock(A,V,X,Y)        the effect V = X of A is changed by the next action to Y, which does
%                            not entail X: while that action runs, A's atomic tree sees its
%                            effect broken and re-runs A forever.
%   no_change(A)             action A changes no variable.
%   goal_not_reached(A,V,X)  the last action A ends with V = X, which does not entail the task goal.
%   flip_inside(A,V,X,Y)     inside action A, V leaves X for Y and later comes back to X (two
%                            actions merged by segmentation); the first such flip of V in A.
%   retry(A,V)               the flip of V inside A is a retry: of A's own change (V reaches the
%                            value A ends with, leaves it and comes back to it: a re-grasp, close,
%                            open, close), or of the previous action's change of V (V leaves the
%                            value that action gave it and comes back before anything else changes
%                            in A: a re-grasp in the pause after the grasp). Not a conflict of its
%                            own; repairs.lp accepts it.
%   conflict(A)              action A takes part in some conflict.

livelock(A,V,X,Y) :- eff(A,V,X), next(A,B), changed(B,V), value(B,V,Y), not entails(V,Y,X).

no_change(A) :- action(A), not changed(A,_).

goal_not_reached(A,V,X) :- last(A), task_goal(V,G), value(A,V,X), not entails(V,X,G).

% Flips are found on the points of the demonstration in time order: boundary K is the point (K,0)
% and interior sample S of the segment after boundary K is the point (K,S). Tuples compare
% lexicographically, so an action (merged or not) covers a contiguous range of points.
#defined sample/2.
#defined inside/4.

inside_known(A,S,V) :- inside(A,S,V,_).
at((K,0),V,X) :- value(K,V,X).
at((A-1,S),V,X) :- inside(A,S,V,X).
at((A-1,S),V,unknown) :- sample(A,S), variable(V), not inside_known(A,S,V).

point((K,0)) :- boundary(K).
point((A-1,S)) :- sample(A,S).
after((A-1,S-1),(A-1,S)) :- sample(A,S).
after((A-1,M),(A,0)) :- boundary(A), boundary(A-1), M = #max{ S : sample(A,S) ; 0 }.

covers(A,P) :- start(A,K), point(P), (K,0) <= P, P <= (A,0).

leaves(A,V,P,X,Y) :- covers(A,P), after(P,Q), covers(A,Q), at(P,V,X), at(Q,V,Y), X != Y.
latest(A,V,X,L) :- leaves(A,V,_,X,_), L = #max{ P : covers(A,P), at(P,V,X) }.
returns(A,V,P) :- leaves(A,V,P,X,_), latest(A,V,X,L), P < L.
flip_inside(A,V,X,Y) :- returns(A,V,_), P = #min{ Q : returns(A,V,Q) }, leaves(A,V,P,X,Y).

% Replayed as one motion, the action goes to its final value once and leaves the retry out.
retry(A,V) :- flip_inside(A,V,X,_), changed(A,V), value(A,V,X).

% Replayed, the previous action reaches its value once and A starts from it.
differs(A,V,P) :- covers(A,P), start(A,K), value(K,V,X), at(P,V,Y), X != Y.
left(A,V,L) :- flip_inside(A,V,_,_), L = #min{ P : differs(A,V,P) }.
back(A,V,R) :- left(A,V,L), start(A,K), value(K,V,X),
               R = #min{ Q : covers(A,Q), at(Q,V,X), L < Q }.
retry(A,V) :- flip_inside(A,V,X,_), start(A,K), value(K,V,X), next(P,A), changed(P,V),
              back(A,V,R), not differs(A,W,Q) : variable(W), W != V, covers(A,Q), Q <= R.

conflict(A) :- livelock(A,_,_,_).
conflict(B) :- livelock(A,_,_,_), next(A,B).
conflict(A) :- no_change(A).
conflict(A) :- goal_not_reached(A,_,_).
conflict(A) :- flip_inside(A,_,_,_).
