"""score_methods: methods that paste one patch share one PQGD run, and score exactly as separate runs."""

from __future__ import annotations

import torch

from qfaap.attack.masks import draw_placements
from qfaap.attack.scoring import Method, score_methods
from qfaap.models import create_model

S = 36  # GG-CNN needs a multiple of 12


def _batches(n_batches=2, b=3):
    g = torch.Generator().manual_seed(0)
    out = []
    for i in range(n_batches):
        rects = [torch.tensor([[18.0, 18.0, 0.3, 12.0, 6.0]]) for _ in range(b)]
        out.append({"rgb": torch.rand(b, 3, S, S, generator=g), "depth": torch.rand(b, 1, S, S, generator=g),
                    "rects": rects, "index": torch.arange(i * b, (i + 1) * b), "id": [f"{i}-{j}" for j in range(b)]})
    return out


def _score(model, methods, batches):
    table = draw_placements("square", 6, generator=torch.Generator().manual_seed(1))
    return score_methods(model, batches, table, methods, device=torch.device("cpu"), channels_last=False,
                         pqgd_kw={"step": 0.02, "eps": 0.1}, o_acc_for=("original",), timed=True, ring_px=4)[0]


def test_shared_patch_runs_pqgd_once_to_the_largest_n_and_scores_as_separate_runs():
    torch.manual_seed(0)
    model = create_model("ggcnn", in_channels=3, channel_size=8, input_size=S).eval()
    patch = torch.rand(3, S, S, generator=torch.Generator().manual_seed(2))
    calls = []
    model.register_forward_hook(lambda *_: calls.append(1))
    batches = _batches()
    iters = (0, 1, 3, 5)
    shared = [Method("original", None)] + [Method(f"N={k}", patch, k) for k in iters]
    separate = [Method("original", None)] + [Method(f"N={k}", patch.clone(), k) for k in iters]

    res_shared = _score(model, shared, batches)
    shared_calls, calls[:] = len(calls), []
    res_separate = _score(model, separate, batches)
    # per batch: 5 iterations + one prediction per method (5), against 0+1+3+5 iterations + 5;
    # the warm-up adds one iteration and one prediction on the first batch either way
    assert shared_calls == 2 * (5 + 5) + 2
    assert len(calls) == 2 * (9 + 5) + 2
    for name in res_shared:
        for key in ("q_acc", "q_acc_raw", "o_acc", "ring_max_q"):
            a, b = res_shared[name][key], res_separate[name][key]
            assert (a != a and b != b) or a == b, (name, key, a, b)
        assert res_shared[name]["seconds_per_image"] > 0
    # the iterates differ, so the rows would catch an N scored on the wrong iterate
    assert len({res_shared[f"N={k}"]["q_acc"] for k in iters}) > 2
