; Square: TAMP grasps the nut and carries it to the pre-insertion pose; the human inserts it
; onto the square peg. q0: the robot's observed configuration; p0: the nut's observed pose.
(define (problem square)
  (:domain hitl-tamp)
  (:objects nut - movable
            peg table - fixture
            q0 p0)
  (:init (Graspable nut) (Stackable nut table) (Attachable nut peg)
         (Anchored peg) (Anchored table)
         (Conf q0) (AtConf q0) (Empty) (CanMove)
         (Pose nut p0) (AtPose nut p0)
         (= (total-cost) 0))
  (:goal (and (Attached nut peg) (Empty)))
  (:metric minimize (total-cost)))
