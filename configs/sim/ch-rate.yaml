# qfaap sim-trials --config configs/sim/ch-rate.yaml --checkpoint MODEL.pt --patch AQP.png --out runs/ch-rate
# Table IX: 10 clutter scenes of 10 novel objects x 10 trials; the robot executes each method's grasp.
protocol: ch-rate
methods: [original, original-sz, qfaap, noise-sz]
scenes: 10
objects_per_scene: 10
trials: 10
pqgd_iters: 5
safety_margin_px: 0   # the paper's Eq. 14; 8 removes the rim of grasps next to the hand (docs/sim-trials.md, "Results")
seed: 0
workers: 2
save_frames: 10
