# A 2.67 km drive through the simulated town (the simulator's `town` scene: 1068 scans of
# 400 x 448 bins to 112 m, 10 m/s), mapped as the car drives: the grid has no bound and grows
# in 64 x 64 blocks. OS-CFAR, Swerling I likelihoods, the moment filter. The whole drive takes
# minutes; examples/town.py runs it with the moment filter and the particle filter (N = 100).
seed: 0
source:      {type: simulator, scene: town}
noise_model: {type: exponential}
detector:    {type: os, pfa: 1.0e-6, n_train: 20, n_guard: 2}
likelihood:  {type: swerling1}
filter:      {type: moment}
grid:        {resolution_m: 0.5}                # grows with the drive
output:      {dir: out/town, exporters: [npz, png, nav2, tiles]}
