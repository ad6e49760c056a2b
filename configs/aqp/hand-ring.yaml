# Beyond the paper (SPEC §13), off by default: optimise inside hand silhouettes touching an object,
# plus a neighbourhood term lambda * max(normalised Q in an r-px band around the mask).
# The probe in SPEC §13 found lambda=1, r=8 (at 128 px) helped the neighbour suppression; lambda=3
# turned the patch into a pure suppressor (low Q-ACC). Scale r with the input size.
placement: hand
ring_weight: 1.0
ring_px: 14          # ~8 px at 128 px, scaled to 224 px
variant: paper
quality_norm: minmax
best_metric: ring_max_q   # keep the epoch that leaves the band darkest, not the most attractive one
