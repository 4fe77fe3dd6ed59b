% explanations.lp: why each pre/effect condition is there, read off the derivation (design §5).
%
% Input: none of its own.
% Used (from conditions.lp):
%   start/2, next/2, value/3, pre/3, eff/3, eff_changed/3, eff_needed/3, eff_goal/3
% Output:
%   reason(A,Role,V,X,Why)  condition V = X of action A, Role = pre or eff, is there because of Why:
%     holds_before(K)       (pre) V = X holds at boundary K, where A starts;
%     changed(F,K0,K1)      (eff) V changed from F (maybe unknown) to X during A, which runs
%                           from boundary K0 to K1;
%     needed_by(B)          (eff) the next action B needs V = X and does not change V
%                           (the paper's blue);
%     task_goal             (eff) A is the last action and V = X is the target's final relation.
%   A condition can have several reasons; every condition has at least one.

reason(A,pre,V,X,holds_before(K)) :- pre(A,V,X), start(A,K).
reason(A,eff,V,X,changed(F,K,A)) :- eff(A,V,X), eff_changed(A,V,X), start(A,K), value(K,V,F).
reason(A,eff,V,X,needed_by(B)) :- eff(A,V,X), eff_needed(A,V,X), next(A,B).
reason(A,eff,V,X,task_goal) :- eff(A,V,X), eff_goal(A,V,X).
