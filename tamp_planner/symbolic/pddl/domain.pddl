; HITL-TAMP domain (paper Sec. 2-3): the robot moves, picks and places; a human attaches.
;
; Continuous values (grasps ?g, poses ?p, configurations ?q, trajectories ?t) have type object:
; (as in PDDL, `?a ?b - t` gives both ?a and ?b type t, hence the explicit `- object`)
; streams (stream.pddl) produce them. Bodies are typed: `movable` objects can be grasped,
; `fixture`s cannot. Static predicates (constraints) come from the problem or from streams;
; fluents are changed by actions.
(define (domain hitl-tamp)
  (:requirements :strips :typing :negative-preconditions :equality :action-costs :human-actions)
  (:types body - object
          movable fixture - body)
  (:predicates
    ; --- static, given in the problem ---
    (Graspable ?o - movable)
    (Stackable ?o - movable ?r - fixture)
    (Attachable ?o - movable ?o2 - body)
    ; --- static, certified by streams (the paper's constraints) ---
    (Conf ?q)
    (Pose ?o - movable ?p)
    (Supported ?o - movable ?p - object ?r - fixture)
    (Grasp ?o - movable ?g)
    (Kin ?o - movable ?g ?p ?q - object)
    (Traj ?t)
    (Motion ?q1 ?t ?q2)
    (HoldingMotion ?q1 ?t ?q2 - object ?o - movable ?g - object)
    (Safe ?t)
    (AttachGrasp ?o - movable ?g)
    (PreAttach ?o - movable ?p - object ?o2 - body)
    (GoodAttach ?o - movable ?p - object ?o2 - body)
    (HumanAttach ?o - movable ?p ?q - object ?o2 - body)
    ; --- fluents ---
    (AtPose ?o - movable ?p)
    (AtGrasp ?o - movable ?g)
    (AtConf ?q)
    (Empty)
    (Attached ?o - movable ?o2 - body)
    ; a body others can be attached to (fixtures, and whatever was attached to one)
    (Anchored ?o - body)
    ; no two moves in a row (prunes the search)
    (CanMove))
  (:functions (total-cost) - number)

  ; move(q1, t, q2) with the hand empty: Motion(q1, t, q2), Safe(t).
  (:action move
    :parameters (?q1 ?t ?q2)
    :precondition (and (Motion ?q1 ?t ?q2) (Safe ?t) (AtConf ?q1) (Empty) (CanMove)
                       (not (= ?q1 ?q2)))
    :effect (and (AtConf ?q2) (not (AtConf ?q1)) (not (CanMove)) (increase (total-cost) 1)))

  ; move(q1, t, q2) holding ?o with grasp ?g (collision checks include the held object).
  (:action move-holding
    :parameters (?q1 ?t ?q2 - object ?o - movable ?g - object)
    :precondition (and (HoldingMotion ?q1 ?t ?q2 ?o ?g) (Safe ?t) (AtConf ?q1) (AtGrasp ?o ?g)
                       (CanMove) (not (= ?q1 ?q2)))
    :effect (and (AtConf ?q2) (not (AtConf ?q1)) (not (CanMove)) (increase (total-cost) 1)))

  ; pick(o, g, p, q): con Grasp(o, g), Pose(o, p), [f(q) * g = p] (Kin).
  (:action pick
    :parameters (?o - movable ?g ?p ?q)
    :precondition (and (Grasp ?o ?g) (Pose ?o ?p) (Kin ?o ?g ?p ?q)
                       (AtPose ?o ?p) (Empty) (AtConf ?q) (not (Anchored ?o)))
    :effect (and (AtGrasp ?o ?g) (CanMove) (not (AtPose ?o ?p)) (not (Empty))
                 (increase (total-cost) 1)))

  ; place(o, g, p, q): the inverse of pick.
  (:action place
    :parameters (?o - movable ?g ?p ?q)
    :precondition (and (Grasp ?o ?g) (Pose ?o ?p) (Kin ?o ?g ?p ?q)
                       (AtGrasp ?o ?g) (AtConf ?q))
    :effect (and (AtPose ?o ?p) (Empty) (CanMove) (not (AtGrasp ?o ?g))
                 (increase (total-cost) 1)))

  ; attach(o, g, p, q, p^, q^, o'): the human attaches the held ?o to ?o2 (insert, hang...).
  ; The outcome ?ph, ?qh is unknown at planning time: GoodAttach and HumanAttach are certified
  ; optimistically by the :human-outcome stream `human-attach` (optimistic determinization).
  (:action attach
    :human
    :parameters (?o - movable ?g ?p ?q ?ph ?qh - object ?o2 - body)
    :precondition (and (AttachGrasp ?o ?g) (PreAttach ?o ?p ?o2) (Kin ?o ?g ?p ?q)
                       (GoodAttach ?o ?ph ?o2) (HumanAttach ?o ?ph ?qh ?o2)
                       (AtGrasp ?o ?g) (AtConf ?q) (Anchored ?o2) (not (= ?o ?o2)))
    :effect (and (AtPose ?o ?ph) (Empty) (Attached ?o ?o2) (AtConf ?qh) (Anchored ?o) (CanMove)
                 (not (AtGrasp ?o ?g)) (not (AtConf ?q)) (increase (total-cost) 1))))
