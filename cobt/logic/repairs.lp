% repairs.lp: the smallest edits after which the chained tree can run (design §5).
%
% Input: none of its own (the facts of conditions.lp and conflicts.lp).
% Used (from conditions.lp, conflicts.lp):
%   boundary/1, eff_changed/3, livelock/4, no_change/1, retry/2; and it defines the hooks
%   merge/1 and drop/2 that conditions.lp reads.
% Output:
%   merge(K)    boundary K is dropped: the two actions meeting at K become one action.
%   drop(A,V)   the effect condition of action A on V is not checked.
%   accept(A,V) the flip of V inside action A is a retry of A's own change, accepted: the
%               action runs as one motion to its final value (not an edit, not counted).
%   Every optimal model is one smallest repair (edits counted one each). A repair removes every
%   livelock and every action that changes nothing; goal_not_reached, and a flip that is no
%   retry, need a new demonstration or segmentation and are not repaired here.

inner(K) :- boundary(K), boundary(K-1), boundary(K+1).

{ merge(K) : inner(K) }.

% Only an effect that changed can be broken by the next action (see livelock/4).
{ drop(A,V) : eff_changed(A,V,_) }.

% A merged re-grasp is the same retry as a re-grasp inside one pause: both are accepted.
accept(A,V) :- retry(A,V).

:- livelock(_,_,_,_).
:- no_change(_).

#minimize { 1,merge,K : merge(K) ; 1,drop,A,V : drop(A,V) }.
