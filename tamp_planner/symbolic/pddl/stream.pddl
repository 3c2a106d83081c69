; Streams of the HITL-TAMP domain, in PDDLStream's format. The tamp_planner crate implements
; them in Rust (tamp_symbolic::StreamEvaluator); stream names are the contract.
(define (stream hitl-tamp)
  ; Grasps of an object from its shape.
  (:stream sample-grasp
    :inputs (?o) :domain (Graspable ?o)
    :outputs (?g) :certified (Grasp ?o ?g))
  ; Learned grasps G^o that let the human attach (paper Sec. 3.2); usable for picking too.
  (:stream sample-attach-grasp
    :inputs (?o) :domain (Graspable ?o)
    :outputs (?g) :certified (and (Grasp ?o ?g) (AttachGrasp ?o ?g)))
  ; Stable placements of ?o on the support region ?r.
  (:stream sample-pose
    :inputs (?o ?r) :domain (Stackable ?o ?r)
    :outputs (?p) :certified (and (Pose ?o ?p) (Supported ?o ?p ?r)))
  ; Learned pre-attach poses P^o_o' (relative to ?o2), just before the human's attach.
  (:stream sample-pre-attach
    :inputs (?o ?o2) :domain (Attachable ?o ?o2)
    :outputs (?p) :certified (PreAttach ?o ?p ?o2))
  ; Inverse kinematics for grasping ?o at ?p with ?g: f(q) * g = p.
  (:stream inverse-kinematics
    :inputs (?o ?g ?p) :domain (and (Grasp ?o ?g) (Pose ?o ?p))
    :outputs (?q) :certified (and (Conf ?q) (Kin ?o ?g ?p ?q)))
  ; Inverse kinematics for holding ?o at a pre-attach pose.
  (:stream pre-attach-kinematics
    :inputs (?o ?g ?p ?o2) :domain (and (AttachGrasp ?o ?g) (PreAttach ?o ?p ?o2))
    :outputs (?q) :certified (and (Conf ?q) (Kin ?o ?g ?p ?q)))
  ; Motion planning with the hand empty.
  (:stream plan-free-motion
    :inputs (?q1 ?q2) :domain (and (Conf ?q1) (Conf ?q2))
    :outputs (?t) :certified (and (Traj ?t) (Motion ?q1 ?t ?q2)))
  ; Motion planning holding ?o with grasp ?g.
  (:stream plan-holding-motion
    :inputs (?q1 ?q2 ?o ?g) :domain (and (Conf ?q1) (Conf ?q2) (Grasp ?o ?g))
    :outputs (?t) :certified (and (Traj ?t) (HoldingMotion ?q1 ?t ?q2 ?o ?g)))
  ; Test stream: the trajectory is collision-free against the scene (Safe(t) in the paper).
  (:stream test-safe
    :inputs (?t) :domain (Traj ?t)
    :certified (Safe ?t))
  ; The human's outcome of attach: never evaluated (optimistic determinization); what depends
  ; on ?ph or ?qh is deferred until replanning after the attach.
  (:stream human-attach
    :inputs (?o ?o2) :domain (Attachable ?o ?o2)
    :outputs (?ph ?qh)
    :human-outcome
    :certified (and (GoodAttach ?o ?ph ?o2) (HumanAttach ?o ?ph ?qh ?o2) (Conf ?qh))))
