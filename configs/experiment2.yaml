# The paper's experiment 2 on the simulated car park: OS-CFAR with the paper's settings, the
# Swerling I likelihood estimator and the particle filter (100 particles, paired mixing).
# `python examples/experiment2.py` runs it beside the other filters and the classical
# constant-likelihood log-odds map, and scores them against the ground truth.
seed: 0
source:      {type: simulator, scene: carpark}
noise_model: {type: exponential}
detector:    {type: os, pfa: 1.0e-6, n_train: 20, n_guard: 2}
likelihood:  {type: swerling1}
filter:      {type: particle, n_particles: 100, mixing: paired}
grid:        {resolution_m: 0.25, size_m: [145.0, 85.0], origin_m: [-25.0, -30.0]}
output:      {dir: out/experiment2, exporters: [npz, png, nav2]}
