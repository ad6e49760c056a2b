# qfaap sim-trials --config configs/sim/nd-acc.yaml --checkpoint MODEL.pt --patch AQP.png --out runs/nd-acc
# Table VIII: 10 object pairs (novel objects) x 10 trials, PQGD N = 5 as in the robot experiments.
protocol: nd-acc
methods: [original, original-sz, qfaap, noise-sz]
pairs: 10
trials: 10
pqgd_iters: 5
safety_margin_px: 0   # the paper's Eq. 14; 8 removes the rim of grasps next to the hand (docs/sim-trials.md, "Results")
seed: 0
workers: 2
save_frames: 10
