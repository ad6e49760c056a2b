"""``qfaap prepare-cornell ROOT``: depth TIFFs for Cornell from its point clouds."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(
        name, help=help_text,
        description="Write pcdXXXXd.tiff (float32 metres, holes inpainted) beside each pcdXXXX.txt "
                    "point cloud under ROOT, as GG-CNN's tools do. Existing TIFFs are skipped, so an "
                    "interrupted run resumes.")
    p.add_argument("root", type=Path, help="Cornell root (any folder above the pcdXXXX.txt files)")
    p.add_argument("--overwrite", action="store_true", help="rewrite TIFFs that already exist")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..data.pointcloud import find_point_clouds, prepare_cornell

    total = len(find_point_clouds(args.root))
    written = skipped = 0
    for _, did_write in tqdm(prepare_cornell(args.root, overwrite=args.overwrite), total=total,
                             desc="prepare-cornell", unit="cloud"):
        written += did_write
        skipped += not did_write
    print(f"{written} depth TIFFs written, {skipped} already present, under {args.root}")
    return 0
