# The 18 real RADIATE scans (sequence fog_6_0, Navtech CTS350-X at 100 m range) in
# ../shared/data/real (not part of this repository: RADIATE states no licence for its data).
# Paths here are relative to this file (in an installed copy, to configs/ in the folder the
# command runs in: the repository's root). RADIATE has no radar-synchronised poses, so the sensor
# is held at the map origin: the vehicle drove about 45 m during these 4.2 s, and the map
# repeats every return along the path, once per scan. OS-CFAR with the paper's settings (20
# reference and 2 guard cells a side, Pfa 1e-6).
seed: 0
source:      {type: radiate, path: ../../shared/data/real/radiate-tiny-foggy}
noise_model: {type: exponential}
detector:    {type: os, pfa: 1.0e-6, n_train: 20, n_guard: 2}
likelihood:  {type: fixed_pd, pd: 0.7}
filter:      {type: binary_bayes}
grid:        {resolution_m: 0.25, size_m: [210.0, 210.0], origin_m: [-105.0, -105.0]}
output:      {dir: out/radiate, exporters: [npz, png, nav2]}
