# The README's detector x Pfa x filter study on the simulated car park, run with
#   radarmap sweep configs/study.yaml --grid detector.type=ca,os,go,so \
#     --grid detector.pfa=1e-3,1e-4,1e-5,1e-6 --grid filter.type=binary_bayes,moment \
#     --seeds 2 --out out/study
# The car park of experiment 2 at half the azimuths (200 per scan, 198 scans), Swerling I
# likelihoods with misses at a 30 dB target prior; each filter at its defaults.
seed: 0
source:      {type: simulator, scene: carpark, n_azimuths: 200}
noise_model: {type: exponential}
detector:    {type: os, pfa: 1.0e-6, n_train: 20, n_guard: 2}
likelihood:  {type: swerling1, non_detection: snr_prior, prior_snr_db: 30, shadow_snr_db: null}
filter:      {type: moment}
grid:        {resolution_m: 0.25, size_m: [145.0, 85.0], origin_m: [-25.0, -30.0]}
output:      {dir: out/study, exporters: [npz]}
