"""The probabilistic models of skillcell (paper Sec. III and V-B-2), from the math up.

- ``frames``: poses, quaternions, task parameters ``(A, b)``, state layouts, pose errors.
- ``gaussians``: log-domain Gaussians, sign-folded quaternion deviations, products.
- ``gmm``: a Gaussian mixture in the world frame; ``gmr``: regression by conditioning it.
- ``kmeans``: k-means with greedy k-means++ seeding, EM's initialisation.
- ``tpgmm``: task-parameterised GMMs and their EM.
- ``hsmm``: semi-Markov dynamics and the TP-HSMM skill model, learned from equal stretches of
  time or by EM with durations.
- ``lqt``: trajectory retrieval by linear-quadratic tracking in a tangent space.
- ``storage``: the versioned model archive.
- ``synthetic``: seeded demonstrations of a generic three-frame skill, for tests and benchmarks.
"""
