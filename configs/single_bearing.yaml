# The paper's experiment 1: one bearing, K = 800 range bins to 200 m, two targets and a
# multipath reflection, five scans from a static radar. The grid is one row of cells along
# the beam.
seed: 0
source:      {type: simulator, scene: single_bearing}
noise_model: {type: exponential}
detector:    {type: fixed, pfa: 1.0e-6}
likelihood:  {type: fixed_pd, pd: 0.7}
filter:      {type: binary_bayes}
grid:        {resolution_m: 0.25, size_m: [200.0, 0.25], origin_m: [0.0, -0.125]}
output:      {dir: out/single_bearing, exporters: [npz, png]}
