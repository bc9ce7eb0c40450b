# The 11 real Oxford Radar RobotCar scans in ../shared/data/real (not part of this
# repository: their licence, CC BY-NC-SA 4.0, forbids it). Paths here are relative to this
# file (in an installed copy, to configs/ in the folder the command runs in: the repository's
# root). Map frame: the sensor at the first scan's first azimuth, x forward, y left.
seed: 0
source:      {type: oxford, path: ../../shared/data/real/oxford-radar-robotcar-tiny}
noise_model: {type: exponential}
detector:    {type: fixed, pfa: 1.0e-4}
likelihood:  {type: fixed_pd, pd: 0.7}
filter:      {type: binary_bayes}
grid:        {resolution_m: 0.5}                # grows with the drive
output:      {dir: out/oxford, exporters: [npz, png, nav2]}
