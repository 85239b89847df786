"""Skills learned from demonstration recordings (paper Sec. III-B).

- ``trajectory``: the trajectory model, a TP-HSMM over end-effector pose and finger gap in the
  task-parameter frames each demonstration records, and the references retrieved from it.
- ``conditions``: the precondition and effect models, TP-GMMs over the system state before and
  after the skill, with a confidence comparable across skills and the predicted effect.
- ``symmetry``: the end effector's symmetry, taken out before learning and tried online.
- ``prior``: the covariance prior every skill model shares.
- ``bundle``: the skill bundle (the three models, their manifest and provenance) and what
  planners ask of it.
- ``library``: learning the bundles of every skill in a set of recordings.
- ``parameters``: a skill's task parameters in a cell (state-given and free frames).
"""
