% conditions.lp: the pre/effect rule of design §5.
%
% Input (facts, written by cobt/asp.py):
%   boundary(K)      boundaries K = 0..N of the demonstration.
%   variable(V)      the state variables: g (gripper), o (target object), e (end effector).
%   holds(K,V,X)     V has the known value X at boundary K. No holds/3 for (K,V) means V is
%                    unknown at K (closed world: unknown is the absence of a known value).
% Used (hooks for repairs.lp; empty unless a repair program defines them):
%   merge(K)         boundary K is dropped: the actions meeting at K become one action.
%   drop(A,V)        the effect condition of action A on V is not checked.
% Output:
%   action(A)        action A is the segment that ends at boundary A ...
%   start(A,K)       ... and starts at boundary K (K = A-1 unless a merge dropped a boundary).
%   next(A,B)        action B follows action A.
%   last(A)          A is the last action.
%   value(K,V,X)     the value of V at boundary K, X = unknown when not known.
%   changed(A,V)     the value of V at the end of A differs from its start (unknown is a value).
%   pre(A,V,X)       precondition of A: every known value holding when A starts.
%   eff(A,V,X)       effect condition of A: the union of
%     eff_changed(A,V,X)  the known values that changed during A (the paper's red),
%     eff_needed(A,V,X)   the values in pre(B) of the next action B that B does not change
%                         (the paper's blue),
%     eff_goal(A,V,X)     for the last action, the final value of the task goal's variable;
%   task_goal(V,G)   the task aims at V = G (the target object on its goal).
%   entails(V,Y,X)   a condition V = X is satisfied while V has the value Y.

% Domain knowledge (design §4): o = on_goal entails o = near, so a condition o = near holds while
% the target is near its goal or on it.
entails(V,X,X) :- holds(_,V,X).
entails(o,on_goal,near).
task_goal(o,on_goal).

#defined merge/1.
#defined drop/2.

% Actions are the segments between consecutive kept boundaries, named by the boundary they end at,
% so without merges action A runs from boundary A-1 to A.
kept(K) :- boundary(K), not merge(K).
action(A) :- kept(A), kept(K), K < A.
start(A,K) :- action(A), K = #max{ J : kept(J), J < A }.
next(A,B) :- action(A), action(B), start(B,A).
last(A) :- action(A), not next(A,_).

known(K,V) :- holds(K,V,_).
value(K,V,X) :- holds(K,V,X).
value(K,V,unknown) :- boundary(K), variable(V), not known(K,V).

changed(A,V) :- start(A,K), value(K,V,X), value(A,V,Y), X != Y.

pre(A,V,X) :- start(A,K), holds(K,V,X).

eff_changed(A,V,X) :- changed(A,V), holds(A,V,X).
eff_needed(A,V,X) :- next(A,B), pre(B,V,X), not changed(B,V).
eff_goal(A,V,X) :- last(A), task_goal(V,_), holds(A,V,X).

eff(A,V,X) :- eff_changed(A,V,X), not drop(A,V).
eff(A,V,X) :- eff_needed(A,V,X), not drop(A,V).
eff(A,V,X) :- eff_goal(A,V,X), not drop(A,V).
