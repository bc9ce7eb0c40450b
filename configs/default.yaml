# The default pipeline: the simulated car park (the paper's experiment 2) mapped the
# classical way, with a fixed-threshold detector, deterministic likelihoods and the binary
# Bayes (log-odds) filter. `radarmap run` with no config runs this file.
#
# Clamping is off: every bin is a measurement here, including bins hidden behind a car, so
# with OctoMap's clamps the last few scans that see a wall only through the cars would erase
# it (ROC AUC 0.707 with clamps against 0.952 without; see the README).
seed: 0
source:      {type: simulator, scene: carpark}
noise_model: {type: exponential}
detector:    {type: fixed, pfa: 1.0e-4}
likelihood:  {type: fixed_pd, pd: 0.7}
filter:      {type: binary_bayes, clamp_min: null, clamp_max: null}
grid:        {resolution_m: 0.25, size_m: [145.0, 85.0], origin_m: [-25.0, -30.0]}
output:      {dir: out, exporters: [npz, png, nav2]}
