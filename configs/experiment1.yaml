# The paper's experiment 1: one bearing, K = 800 bins to 200 m, two targets and a multipath
# reflection, five scans from a static radar; OS-CFAR with 20 reference and 2 guard cells a
# side and Pfa 1e-6 (the paper's settings), Swerling I likelihoods and the particle filter with
# the paper's mixing from a uniform prior. `python examples/experiment1.py` draws its figures.
seed: 0
source:      {type: simulator, scene: single_bearing}
noise_model: {type: exponential}
detector:    {type: os, pfa: 1.0e-6, n_train: 20, n_guard: 2}
likelihood:  {type: swerling1}
filter:      {type: particle, n_particles: 100, mixing: full, n_likelihood_samples: 100, prior: uniform}
grid:        {resolution_m: 0.25, size_m: [200.0, 0.25], origin_m: [0.0, -0.125]}
output:      {dir: out/experiment1, exporters: [npz]}
