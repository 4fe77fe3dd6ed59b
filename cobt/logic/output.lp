% output.lp: the output contract, the atoms cobt/asp.py reads back (and nothing else).
%
% Input: none.
% Used (from conditions.lp, conflicts.lp, explanations.lp): the predicates shown below.
% Output (see the header of the defining file for each meaning):
%   action(A), start(A,K)                                     conditions.lp
%   pre(A,V,X), eff(A,V,X)                                    conditions.lp
%   livelock(A,V,X,Y), no_change(A), goal_not_reached(A,V,X),
%   flip_inside(A,V,X,Y)                                      conflicts.lp
%   reason(A,Role,V,X,Why)                                    explanations.lp
%   merge(K), drop(A,V), accept(A,V) (only with repairs.lp)  repairs.lp
%   why_not(A,Role,V,X,Why) (only when why_not.lp is loaded)  why_not.lp
%   entails(V,Y,X), task_goal(V,G)                            conditions.lp (the domain
%                                                             knowledge the tree's checks read)

#show action/1.
#show start/2.
#show pre/3.
#show eff/3.
#show livelock/4.
#show no_change/1.
#show goal_not_reached/3.
#show flip_inside/4.
#show reason/5.
#show merge/1.
#show drop/2.
#show accept/2.
#show why_not/5.
#show entails/3.
#show task_goal/2.
