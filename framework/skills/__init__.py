"""Skills learned from demonstration recordings (paper Sec. III-B).

- ``trajectory``: the trajectory model, a TP-HSMM over end-effector pose and finger gap in the
  task-parameter frames each demonstration records, and retrieval of a reference from it.
- ``conditions``: the precondition and effect models, TP-GMMs over the system state before and
  after the skill, with a confidence comparable across skills and the predicted effect.
"""
