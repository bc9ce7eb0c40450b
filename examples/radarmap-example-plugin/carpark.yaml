# The simulated car park with the censored-mean CFAR: `radarmap run carpark.yaml`
seed: 0
source:      {type: simulator, scene: carpark}
noise_model: {type: exponential}
detector:    {type: censored_mean, pfa: 1.0e-6, n_train: 20, n_guard: 2, n_censored: 4}
likelihood:  {type: swerling1, non_detection: snr_prior}
filter:      {type: moment}
grid:        {resolution_m: 0.25, size_m: [145.0, 85.0], origin_m: [-25.0, -30.0]}
output:      {dir: out/censored_mean, exporters: [npz, png]}
