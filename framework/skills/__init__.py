"""Skills learned from demonstration recordings (paper Sec. III-B).

- ``trajectory``: the trajectory model, a TP-HSMM over end-effector pose and finger gap in the
  task-parameter frames each demonstration records, and retrieval of a reference from it.
"""
