"""scripts/oacc_misses.py: its hit share is eval's O-ACC, and every image gets one miss kind."""

from helpers import load_script, train_tiny_ggcnn, write_tiny_assets


def test_hit_share_is_the_eval_o_acc_and_the_kinds_cover_every_image(toy_cornell_root, tmp_path, capsys):
    from qfaap.attack.evaluate import evaluate

    from qfaap.models import save_checkpoint

    _, png = write_tiny_assets(tmp_path, input_size=48, patch_side=48)
    ckpt = tmp_path / "trained.pt"   # trained, so that some top grasps hit and the kinds differ
    save_checkpoint(ckpt, train_tiny_ggcnn(toy_cornell_root, input_size=48, steps=60))
    script = load_script("oacc_misses")
    args = script.argparse.Namespace(dataset="cornell", root=str(toy_cornell_root), split="val", split_mode="image",
                                     limit=None)
    r = script.model_misses(str(ckpt), args)
    res = evaluate(checkpoint=str(ckpt), patch=str(png), dataset="cornell", root=str(toy_cornell_root), split="val",
                   split_mode="image", pqgd_iters=[1], noise=False, batch_size=4)
    assert r["images"] == res.rows[0]["images"] == sum(r["kinds"].values())
    assert r["kinds"]["hit"] / r["images"] == res.rows[0]["o_acc"]
    assert 0 < r["kinds"]["hit"] < r["images"]   # a trained toy model hits some images, not all
    assert script.main(["--checkpoint", str(ckpt), "--dataset", "cornell", "--root", str(toy_cornell_root),
                        "--split", "val"]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith(f"| {ckpt} |")][0]
    assert f"| {r['images']} | {r['kinds']['hit']} (" in line
