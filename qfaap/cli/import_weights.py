"""``qfaap import-weights``: a published GR-ConvNet / QFAAP / GG-CNN model file as a weights-only qfaap checkpoint."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Convert a published grasp-model file into a qfaap checkpoint without running anything from it: pickled whole
models are read with an allowlist (tensors, plain containers and the known upstream classes as inert stand-ins;
any other global is refused). Read:
  GR-ConvNet  github.com/skumra/robotic-grasping, trained-models/ (whole pickled models, e.g.
              cornell-randsplit-rgbd-grconvnet3-drop1-ch16/epoch_30_iou_0.97), and plain state dicts;
  QFAAP       github.com/clee-jaist/QFAAP, the model folders its README links (the same format);
  GG-CNN(2)   github.com/dougsm/ggcnn, release v0.1 (ggcnn_weights_cornell.zip: whole models and
              *_statedict.pt).
qfaap never downloads them. The channel size, dropout, input channels, preprocessing (depth first; depth minus
its crop mean clipped to +-1 m, RGB /255 minus one crop mean) and width scale are read from the file or are the
upstream convention, and recorded in the checkpoint. Example:
  qfaap import-weights epoch_30_iou_0.97 --out grconvnet_cornell_ch16.pt
  qfaap eval --checkpoint grconvnet_cornell_ch16.pt --dataset cornell --root data/cornell --split all \\
      --o-acc-protocol reference"""


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(name, help=help_text, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", help="the published file (a whole pickled model or a state dict)")
    p.add_argument("--out", required=True, help="the qfaap checkpoint to write (e.g. model.pt)")
    p.add_argument("--format", default="auto", choices=("auto", "grconvnet", "ggcnn", "ggcnn2", "state-dict"),
                   help="auto: find the layout from the file; grconvnet / ggcnn / ggcnn2: insist on that network; "
                        "state-dict: insist on a plain state dict (default auto)")
    p.add_argument("--input-size", type=int, default=None,
                   help="the side the network runs at (default: 224 for GR-ConvNet, 300 for GG-CNN / GG-CNN2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..models.upstream import import_weights

    path, conv = import_weights(args.src, args.out, args.format, input_size=args.input_size)
    imp = conv.imported
    kwargs = ", ".join(f"{k}={v}" for k, v in conv.model_kwargs.items())
    print(f"{args.src}: {imp['kind']} {imp['upstream_class'] or ''} ({imp['project'] or 'upstream layout'})".rstrip())
    print(f"-> {path}: {conv.model_name}({kwargs}); width scale {imp['width_scale_px']:g} px")
    return 0
