# The pipeline the README recommends for real Navtech data, chosen by the measurements of
# issue 14 (the README's "A recommended configuration"): SO-CFAR at a design Pfa of 1e-3 (a low
# threshold: the false alarms it lets through are learned, not assumed), Swerling I likelihoods
# with the misses weighed at a 10 dB target prior, false alarms learned per context (near the
# sensor, in the shadow of a strong return, in the clear), one detection per return (its
# peak), and the moment filter (the particle filter's exact limit; its update about a hundred
# times cheaper with these likelihoods).
#
# As written it maps the 11 real Oxford scans in ../shared/data/real (not part of this
# repository: CC BY-NC-SA 4.0), with the dataset's poses. For another source set `source`;
# one without poses (RADIATE, a live radar) also needs `odometry: {type: cfear}`:
#   radarmap run recommended --set "source={type: radiate, path: PATH}" --set odometry.type=cfear
# (a relative PATH given with --set is taken from the folder the command runs in; the one
# below from this file's folder, in an installed copy from configs/ in the working folder)
seed: 0
source:      {type: oxford, path: ../../shared/data/real/oxford-radar-robotcar-tiny}
noise_model: {type: exponential}
detector:    {type: so, pfa: 1.0e-3, n_train: 20, n_guard: 2}
likelihood:
  type: swerling1
  non_detection: snr_prior
  prior_snr_db: 10
  shadow_snr_db: null
  adapt_pfa: true
  pfa_uncertainty: 0.5
  pfa_contexts: true
  spread: peaks
filter:      {type: moment}
odometry:    {type: none}
grid:        {resolution_m: 0.5}                # grows with the drive
output:      {dir: out/recommended, exporters: [npz, png, nav2]}
