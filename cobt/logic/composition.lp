% composition.lp: goal adaptation and the order of a composite behaviour tree (design §9).
%
% Input (facts, written by cobt/asp.py; names as in the knowledge-base queries: a constant when
% a lowercase identifier, else a string):
%   skill(S)                 S is a skill in the knowledge base.
%   target(S,O)              S carries object O (its target).
%   goal(S,G)                S's memorised goal object: where its target ended in the demonstration.
%   object(S,O)              O was tracked in S's demonstration.
%   relative_object(S,A,O)   action A of S moves relative to object O.
%   scene_object(O,I)        O is in the goal scene, the I-th object listed (1-based).
%   role(O,R)                the scene marks O with R = place (a skill must place it) or
%                            reference (it stays where it is); optional.
%   scene_distance(O1,O2,D)  the scene positions of O1 and O2 are D mm apart (both directions).
%   collision_distance(D)    two placed objects closer than D mm collide.
% Used: nothing from other programs.
% Output (shown at the end of this file):
%   match(S,O)               skill S places scene object O (O is S's target).
%   alternative(S,O)         S also carries O, but the skill in match/2 was preferred.
%   reference(S,R,Why)       S's new goal is expressed in R's frame, because Why =
%                              memorised_goal   R is S's memorised goal object, in the scene;
%                              nearest(D)       R is the nearest scene object that S's
%                                               demonstration did not involve, D mm from S's
%                                               target in the scene.
%   before(A,B,Why)          skill A must run before skill B, because Why =
%                              goal_is_reference(R)  A's memorised goal R is B's reference, which B
%                                                    borrowed from the scene (the paper's rule);
%                              reference_is_target(R) B's goal is relative to R, which A places.
%   depth(S,D)               the longest chain of skills that must run before S has D skills.
%   position(S,P)            S runs P-th (1-based): by depth, ties by the scene's listing order.
%   Conflicts (nothing is composed while any holds):
%   unknown_object(O)        O is in no skill's demonstration and not marked role=reference.
%   no_skill(O)              O is marked role=place but no skill carries it.
%   collision(O1,O2,D)       the placed objects O1 < O2 are only D mm apart.
%   circular(A,B)            skills A < B must each run before the other.
%   no_reference(S)          no scene object to express S's new goal in (neither its
%                            memorised goal nor one its demonstration did not involve).
%   missing_object(S,A,O)    action A of S moves relative to O, which the scene lacks.
%   nothing_placed           no scene object is the target of a skill.

#defined role/2.
#defined relative_object/3.
#defined skill_object/2.

% --- matching ---------------------------------------------------------------------------------

% A scene object is memorised when some skill carries it; the scene places every memorised object
% unless it is marked reference (then it only serves as a frame).
memorised(O) :- target(_,O).
to_place(O) :- scene_object(O,_), memorised(O), not role(O,reference).
to_place(O) :- scene_object(O,_), role(O,place).

% Several skills may carry the same object: prefer one whose memorised goal object is in the
% scene (its demonstration is about this scene), then the first by name.
goal_in_scene(S) :- goal(S,G), scene_object(G,_).
candidate(S,O,0) :- to_place(O), target(S,O), goal_in_scene(S).
candidate(S,O,1) :- to_place(O), target(S,O), not goal_in_scene(S).
chosen(O,X) :- to_place(O), X = #min{ (K,S) : candidate(S,O,K) }, X != #sup.
match(S,O) :- chosen(O,(_,S)).
alternative(S,O) :- candidate(S,O,_), not match(S,O).

placed(O) :- match(_,O).

% --- references -------------------------------------------------------------------------------

reference(S,G,memorised_goal) :- match(S,_), goal(S,G), scene_object(G,_).
has_goal_reference(S) :- reference(S,_,memorised_goal).
% Without its memorised goal object, a skill's goal is expressed in the nearest scene object its
% demonstration did not involve (not memorised by it). That object may be one another skill
% changes (the cube's goal inside the drawer that the drawer skill opens): the order below then
% runs that skill first.
frame_candidate(S,R,D) :- match(S,T), not has_goal_reference(S), scene_object(R,_), R != T,
                          not object(S,R), scene_distance(T,R,D).
nearest(S,X) :- match(S,_), not has_goal_reference(S),
                X = #min{ (D,R) : frame_candidate(S,R,D) }, X != #sup.
reference(S,R,nearest(D)) :- nearest(S,(D,R)).
has_reference(S) :- reference(S,_,_).

% --- order ------------------------------------------------------------------------------------

% The paper's rule: when B's goal is expressed in an object R borrowed from the scene (not B's own
% memorised goal) and R is where A's target belongs, A sets up R's surroundings first (opening the
% drawer precedes placing the cube in it). Skills sharing their memorised goal (three kit pieces
% onto one tray) are not ordered by it.
before(A,B,goal_is_reference(R)) :- match(A,_), reference(B,R,_), goal(A,R),
                                    not goal(B,R), A != B.
% Dependency: B's goal is inside an object that A changes.
before(A,B,reference_is_target(R)) :- match(A,R), reference(B,R,_), A != B.

precedes(A,B) :- before(A,B,_).
precedes(A,C) :- precedes(A,B), before(B,C,_).
cyclic(S) :- precedes(S,S).

% Depth: the longest chain of predecessors, bounded by the number of skills so that a cycle
% (reported below) cannot make it grow for ever.
n_matched(N) :- N = #count{ S : match(S,_) }.
level(S,0) :- match(S,_), not cyclic(S).
level(B,L+1) :- before(A,B,_), level(A,L), not cyclic(B), n_matched(N), L < N.
depth(S,D) :- level(S,_), D = #max{ L : level(S,L) }.
key(S,D,I) :- depth(S,D), match(S,T), scene_object(T,I).
position(S,P+1) :- key(S,D,I), P = #count{ S2 : key(S2,D2,I2), (D2,I2) < (D,I) }.

% --- conflicts --------------------------------------------------------------------------------

known(O) :- object(_,O).
known(O) :- target(_,O).
known(O) :- goal(_,O).
unknown_object(O) :- scene_object(O,_), not known(O), not role(O,reference).
no_skill(O) :- role(O,place), not placed(O).
collision(O1,O2,D) :- placed(O1), placed(O2), O1 < O2, scene_distance(O1,O2,D),
                      collision_distance(C), D < C.
circular(A,B) :- precedes(A,B), precedes(B,A), A < B.
no_reference(S) :- match(S,_), not has_reference(S).
missing_object(S,A,O) :- match(S,T), relative_object(S,A,O), O != T, not goal(S,O),
                         not scene_object(O,_).
some_match :- match(_,_).
nothing_placed :- not some_match.

% --- output contract (what cobt/asp.py reads back) --------------------------------------------

#show match/2.
#show alternative/2.
#show reference/3.
#show before/3.
#show depth/2.
#show position/2.
#show unknown_object/1.
#show no_skill/1.
#show collision/3.
#show circular/2.
#show no_reference/1.
#show missing_object/3.
#show nothing_placed/0.
