; Tool Hang: TAMP grasps the frame and approaches the stand, the human inserts it; TAMP grasps
; the tool and approaches the frame, the human hangs it (paper Sec. 2 running example).
(define (problem tool-hang)
  (:domain hitl-tamp)
  (:objects frame tool - movable
            stand table - fixture
            q0 pf0 pt0)
  (:init (Graspable frame) (Graspable tool)
         (Stackable frame table) (Stackable tool table)
         (Attachable frame stand) (Attachable tool frame)
         (Anchored stand) (Anchored table)
         (Conf q0) (AtConf q0) (Empty) (CanMove)
         (Pose frame pf0) (AtPose frame pf0)
         (Pose tool pt0) (AtPose tool pt0)
         (= (total-cost) 0))
  (:goal (and (Attached frame stand) (Attached tool frame) (Empty)))
  (:metric minimize (total-cost)))
