% why_not.lp: why a pre/effect condition is absent, read off the derivation (design §5).
%
% Input (facts, written by cobt/asp.py):
%   ask(A,Role,V,X)   the condition V = X of action A, Role = pre or eff, asked about.
% Used (from conditions.lp):
%   action/1, start/2, next/2, last/1, value/3, changed/2, pre/3, eff/3, eff_changed/3,
%   eff_needed/3, eff_goal/3, task_goal/2, entails/3, drop/2
% Output:
%   why_not(A,Role,V,X,Why)  the asked condition is absent because of Why (every Why that
%   applies; at least one for every asked condition):
%     present               it is not absent: A has the condition (explanations.lp says why);
%     no_action(N)          A is not an action; the actions are 1..N;
%     entailed_by(Y)        A has the condition V = Y, which entails V = X, instead;
%     starts_other(K,Y)     (pre) V = Y, not X, at boundary K where A starts (Y may be unknown);
%     ends_other(K,Y)       (eff) V = Y, not X, at boundary K where A ends, so X is neither
%                           achieved by A, nor handed on to the next action, nor the task goal;
%     dropped               (eff) a repair stopped checking A's effect on V;
%   and, when V = X holds at the end of A (each route of the effect rule that fails):
%     unchanged(K)          (not changed) V = X already holds at boundary K where A starts;
%     last                  (not needed) A is the last action: no next action needs V = X;
%     next_changes(B,Y)     (not needed) the next action B changes V (to Y), so A does not hand
%                           V = X on to B: B would break it while A's tree checks it;
%     not_last(B)           (not the goal) V is the task goal's variable, but A is not the last
%                           action (B follows);
%     goal_on(W)            (not the goal) the task goal is on W, not on V.

#defined ask/4.

asked(A,R,V,X) :- ask(A,R,V,X).

why_not(A,pre,V,X,present) :- asked(A,pre,V,X), pre(A,V,X).
why_not(A,eff,V,X,present) :- asked(A,eff,V,X), eff(A,V,X).
absent(A,R,V,X) :- asked(A,R,V,X), not why_not(A,R,V,X,present).

why_not(A,R,V,X,no_action(N)) :- absent(A,R,V,X), not action(A), N = #max{ B : action(B) }.

why_not(A,pre,V,X,entailed_by(Y)) :- absent(A,pre,V,X), pre(A,V,Y), Y != X, entails(V,Y,X).
why_not(A,eff,V,X,entailed_by(Y)) :- absent(A,eff,V,X), eff(A,V,Y), Y != X, entails(V,Y,X).

why_not(A,pre,V,X,starts_other(K,Y)) :- absent(A,pre,V,X), start(A,K), value(K,V,Y), Y != X.

% An effect V = X is derived by one of three routes (conditions.lp), each needing V = X at the
% end of A; a repair can drop it afterwards.
derivable(A,V,X) :- eff_changed(A,V,X).
derivable(A,V,X) :- eff_needed(A,V,X).
derivable(A,V,X) :- eff_goal(A,V,X).

why_not(A,eff,V,X,dropped) :- absent(A,eff,V,X), derivable(A,V,X), drop(A,V).

underived(A,V,X) :- absent(A,eff,V,X), action(A), not derivable(A,V,X).
why_not(A,eff,V,X,ends_other(A,Y)) :- underived(A,V,X), value(A,V,Y), Y != X.

ends_with(A,V,X) :- underived(A,V,X), value(A,V,X).
why_not(A,eff,V,X,unchanged(K)) :- ends_with(A,V,X), start(A,K), not changed(A,V).
why_not(A,eff,V,X,last) :- ends_with(A,V,X), last(A).
why_not(A,eff,V,X,next_changes(B,Y)) :- ends_with(A,V,X), next(A,B), changed(B,V), value(B,V,Y).
why_not(A,eff,V,X,not_last(B)) :- ends_with(A,V,X), task_goal(V,_), next(A,B).
why_not(A,eff,V,X,goal_on(W)) :- ends_with(A,V,X), task_goal(W,_), W != V.
