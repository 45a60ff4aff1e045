"""Network, losses, a 2-step training smoke run and the ONNX round trip (skipped without torch)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from bevtrack_train.config import load_config  # noqa: E402
from bevtrack_train.kitti import Dataset  # noqa: E402
from bevtrack_train.losses import chamfer_sum, gather_anchors, rank_loss, total_loss  # noqa: E402
from bevtrack_train.model import DoubleSiamese  # noqa: E402
from bevtrack_train.samples import SampleSource  # noqa: E402
from bevtrack_train.train import forward, main, to_device  # noqa: E402


@pytest.fixture(scope="module")
def small_cfg(config):
    return replace(config, siamese3d=replace(config.siamese3d, points=64))


def test_feature_and_score_map_sizes(config):
    m = DoubleSiamese(config, 0.25)
    mp, sp = config.bev.model_size_px, config.bev.search_size_px
    f_model = m.rpn.backbone(torch.zeros(1, 3, mp, mp), "template")
    f_search = m.rpn.backbone(torch.zeros(1, 3, sp, sp), "search")
    assert f_model.shape[-2:] == (6, 6) and f_search.shape[-2:] == (22, 22)
    assert DoubleSiamese(config, 1.0).rpn.backbone.out_channels == 256
    cls, reg = m.rpn(torch.zeros(3, 3, mp, mp), torch.zeros(3, 3, sp, sp))
    s, k = config.rpn.score_size, config.rpn.anchor_count
    assert cls.shape == (3, k, s, s) and reg.shape == (3, 2 * k, s, s)


def test_correlation_matches_grouped_convolution(config):
    m = DoubleSiamese(config, 0.25).eval()
    x = torch.randn(2, m.rpn.c, 20, 20)
    kernel = torch.randn(2, config.rpn.anchor_count, m.rpn.c * 16)
    got = m.rpn._correlate(x, kernel)
    w = kernel.reshape(2 * config.rpn.anchor_count, m.rpn.c, 4, 4)
    ref = torch.nn.functional.conv2d(x.reshape(1, -1, 20, 20), w, groups=2).reshape(2, -1, 17, 17)
    assert torch.allclose(got, ref * (m.rpn.c * 16) ** -0.5, atol=1e-4)


def test_gather_follows_anchor_index_layout():
    cls = torch.arange(2 * 5 * 17 * 17, dtype=torch.float32).reshape(2, 5, 17, 17)
    reg = torch.zeros(2, 10, 17, 17)
    reg[1, 2 * 3 + 1, 4, 6] = 7.0
    a = 3 * 289 + 4 * 17 + 6
    logits, r = gather_anchors(cls, reg, torch.tensor([[a], [a]]))
    assert logits[0, 0] == cls[0, 3, 4, 6] and r[1, 0, 1] == 7.0 and r[1, 0, 0] == 0.0


def test_losses_shapes_and_chamfer(config, tiny_root: Path, small_cfg):
    a = torch.tensor([[[0.0, 0, 0], [1, 0, 0]]])
    b = torch.tensor([[[0.0, 0, 0], [0, 2, 0], [1, 0, 0]]])
    assert float(chamfer_sum(a, b)[0]) == pytest.approx(4.0)  # (0, 2, 0) → (0, 0, 0)
    src = SampleSource(Dataset(tiny_root), [0, 1], "Car", small_cfg, progress=False)
    batch = src.batch(1, 0, 0, 2)
    m_cand = config.rpn.samples_per_frame + config.train.jitter_candidates
    assert batch["cand_points"].shape == (2, m_cand, 64, 3)
    m = DoubleSiamese(small_cfg, 0.25)
    t = to_device(batch, torch.device("cpu"))
    parts = total_loss(forward(m, t), t, config.train.optim("paper"))
    assert set(parts) == {"loss", "cls", "reg", "tr", "comp", "rank"}
    assert all(v.dim() == 0 and torch.isfinite(v) for v in parts.values())
    parts["loss"].backward()
    assert m.rpn.backbone.convs[0].weight.grad is not None


def test_batches_are_deterministic(tiny_root: Path, small_cfg):
    src = SampleSource(Dataset(tiny_root), [0, 1], "Car", small_cfg, progress=False)
    a, b = src.batch(5, 0, 3, 2), src.batch(5, 0, 3, 2)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["search_bev"], src.batch(5, 0, 4, 2)["search_bev"])


def test_two_step_training_and_resume(tiny_root: Path, tmp_path: Path):
    args = [
        "--data",
        str(tiny_root),
        "--out",
        str(tmp_path),
        "--width",
        "0.125",
        "--points",
        "32",
        "--batch-size",
        "2",
        "--steps-per-epoch",
        "2",
        "--epochs",
        "2",
        "--val-split",
        "val",
        "--val-steps",
        "1",
        "--no-progress",
    ]
    assert main([*args, "--max-steps", "2"]) == 0
    steps = [json.loads(x) for x in (tmp_path / "steps.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [1, 2] and all(np.isfinite(s["loss"]) for s in steps)
    assert (tmp_path / "last.pt").exists() and (tmp_path / "best.pt").exists()
    epochs = [json.loads(x) for x in (tmp_path / "epochs.jsonl").read_text().splitlines()]
    assert "val_top16_recall50" in epochs[0]
    assert main([*args, "--resume"]) == 0
    steps = [json.loads(x) for x in (tmp_path / "steps.jsonl").read_text().splitlines()]
    assert [s["step"] for s in steps] == [1, 2, 3, 4]
    pytest.importorskip("onnx")
    from bevtrack_train.export import main as export_main

    out = tmp_path / "models"
    assert export_main(["--checkpoint", str(tmp_path / "best.pt"), "--out", str(out)]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["training"]["width"] == 0.125 and man["config"]["siamese3d"]["points"] == 32
    assert man["training"]["train_scenes"] == [0, 1] and len(man["data_fingerprint"]) == 64
    assert "top16_recall50" in man["validation"]


def test_export_round_trip(tmp_path: Path, small_cfg):
    pytest.importorskip("onnx")
    from bevtrack_train.export import export

    torch.manual_seed(0)
    m = DoubleSiamese(small_cfg, 0.125)
    man = export(m, small_cfg, tmp_path, {"training": None})
    assert set(man["graphs"]) == {"template", "search_rpn", "pointnet"}
    assert all(g["within_25MB"] for g in man["graphs"].values())
    assert man["graphs"]["search_rpn"]["inputs"][0] == {
        "name": "search_bev",
        "shape": [-1, 3, small_cfg.bev.search_size_px, small_cfg.bev.search_size_px],
    }
    assert man["graphs"]["pointnet"]["inputs"][0]["shape"] == [-1, -1, 3]
    cases = json.loads((tmp_path / "golden" / "bev_cases.json").read_text())["cases"]
    assert len(cases) == 3 and np.load(tmp_path / cases[0]["files"]["search_bev"]).any()
    ort = pytest.importorskip("onnxruntime")
    assert max(man["ort_vs_torch_max_abs_diff"].values()) < 1e-4
    # Dynamic batch: one sample through the PointNet graph, with another point count.
    sess = ort.InferenceSession(str(tmp_path / "pointnet.onnx"), providers=["CPUExecutionProvider"])
    pts = np.random.default_rng(0).normal(size=(1, 100, 3)).astype(np.float32)
    (emb,) = sess.run(["embedding"], {"points": pts})
    with torch.no_grad():
        ref = m.eval().siamese3d.encoder(torch.from_numpy(pts)).numpy()
    assert np.abs(emb - ref).max() < 1e-4


def test_each_branch_keeps_its_own_batch_statistics(config):
    # The shared convolutions see template and search rasters in separate passes; one set of
    # BatchNorm statistics for both would match neither at eval time (see model.Backbone).
    torch.manual_seed(0)
    m = DoubleSiamese(config, 0.125)
    mp, sp = config.bev.model_size_px, config.bev.search_size_px
    mb, sb = torch.rand(3, 3, mp, mp), 3.0 * torch.rand(3, 3, sp, sp)
    bb = m.rpn.backbone
    with torch.no_grad():
        m.train().rpn(mb, sb)
        for branch, x in (("template", mb), ("search", sb)):
            mean = bb.convs[0](x).mean(dim=(0, 2, 3))
            momentum = bb.norms[branch][0].momentum
            got = bb.norms[branch][0].running_mean
            assert torch.allclose(got, momentum * mean, atol=1e-5), branch
        # In eval mode a sample scores alone as it does within a batch.
        cls_all, _ = m.eval().rpn(mb, sb)
        cls_one, _ = m.rpn(mb[:1], sb[:1])
    assert torch.allclose(cls_all[:1], cls_one, atol=1e-5)


def test_samples_without_rasters_draw_the_same_3d_fields(tiny_root: Path, small_cfg):
    ds = Dataset(tiny_root)
    full = SampleSource(ds, [0, 1], "Car", small_cfg, progress=False).batch(2, 0, 1, 3)
    bare = SampleSource(ds, [0, 1], "Car", small_cfg, progress=False, rasters=False)
    b = bare.batch(2, 0, 1, 3)
    assert "search_bev" not in b and "model_bev" not in b
    assert set(b) == set(full) - {"search_bev", "model_bev"}
    assert all(np.array_equal(b[k], full[k]) for k in b)


def test_samples_without_shapes_draw_the_same_rpn_fields(tiny_root: Path, small_cfg):
    ds = Dataset(tiny_root)
    full = SampleSource(ds, [0, 1], "Car", small_cfg, progress=False).batch(2, 0, 1, 3)
    bare = SampleSource(ds, [0, 1], "Car", small_cfg, progress=False, shapes=False)
    b = bare.batch(2, 0, 1, 3)
    shape_fields = {"cand_points", "sim_target", "cand_dist_m", "model_points"}
    assert set(b) == set(full) - shape_fields
    assert all(np.array_equal(b[k], full[k]) for k in b)


def test_jittered_candidates_sit_around_the_ground_truth(tiny_root: Path, small_cfg):
    cfg = replace(
        small_cfg, train=replace(small_cfg.train, jitter_candidates=5, jitter_std=(0.01, 0.01, 0.1))
    )
    b = SampleSource(Dataset(tiny_root), [0, 1], "Car", cfg, progress=False).batch(1, 0, 0, 2)
    n_anchor = cfg.rpn.samples_per_frame
    assert b["cand_points"].shape == (2, n_anchor + 5, 64, 3)
    assert b["cand_dist_m"][:, n_anchor:].max() < 0.1
    assert b["sim_target"][:, n_anchor:].min() > 0.99


def tiny_joint_run(tiny_root: Path, tmp_path: Path) -> tuple[list[str], Path]:
    """The arguments of a tiny run on the synthetic data set, and a 2-step joint run made with
    them (width 0.125) in tmp_path/joint."""
    common = ["--data", str(tiny_root), "--points", "32", "--batch-size", "2"]
    common += ["--steps-per-epoch", "2", "--val-steps", "1", "--no-progress"]
    joint = tmp_path / "joint"
    assert main([*common, "--out", str(joint), "--width", "0.125", "--max-steps", "2"]) == 0
    return common, joint


def test_stage_siamese3d_trains_the_3d_branch_only(tiny_root: Path, tmp_path: Path):
    common, joint = tiny_joint_run(tiny_root, tmp_path)
    with pytest.raises(SystemExit):
        main([*common, "--out", str(tmp_path / "bad"), "--stage", "siamese3d"])
    s3d = tmp_path / "s3d"
    args = [*common, "--out", str(s3d), "--stage", "siamese3d", "--init", str(joint / "best.pt")]
    assert main([*args, "--max-steps", "2", "--jitter-candidates", "3"]) == 0
    init = torch.load(joint / "best.pt", weights_only=False)["model"]
    got = torch.load(s3d / "last.pt", weights_only=False)
    rpn = [k for k in init if k.startswith("rpn.")]
    s3 = [k for k in init if k.startswith("siamese3d.") and init[k].dtype.is_floating_point]
    assert rpn and all(torch.equal(init[k], got["model"][k]) for k in rpn)
    assert any(not torch.equal(init[k], got["model"][k]) for k in s3)
    assert got["meta"]["stage"] == "siamese3d" and got["meta"]["width"] == 0.125
    assert got["meta"]["jitter_candidates"] == 3
    # Φ3D starts afresh, so a siamese3d run from a siamese3d checkpoint starts its stream at 0.
    again = tmp_path / "s3d-again"
    chained = [*common, "--out", str(again), "--stage", "siamese3d", "--init", str(s3d / "last.pt")]
    assert main([*chained, "--max-steps", "1"]) == 0
    assert torch.load(again / "last.pt", weights_only=False)["meta"]["stream_offset"] == 0
    epoch = json.loads((s3d / "epochs.jsonl").read_text().splitlines()[0])
    assert "val_sim_pick_dist_m" in epoch and "val_top16_recall50" not in epoch


def test_rank_loss_prefers_the_order_of_the_targets(config):
    opt = config.train.optim("adam_rank")
    target = torch.tensor([[1.0, 0.9, 0.1, 1e-12]])
    right = rank_loss(torch.tensor([[0.9, 0.5, -0.5, -0.9]]), target, opt)
    swapped = rank_loss(torch.tensor([[0.5, 0.9, -0.5, -0.9]]), target, opt)
    assert float(right) < float(swapped)
    # Sharpened targets q ∝ ρ^k: the exact candidate takes most of the mass (1 : 0.9^16 ≈ 0.19)
    # and the loss is lowest where the prediction equals q.
    q = torch.softmax(opt.rank_sharpen * target.log(), dim=1)
    at_q = rank_loss(opt.rank_temperature * q.clamp_min(1e-12).log(), target, opt)
    assert q[0, 0] > 0.8 and float(at_q) <= float(right) and float(at_q) < float(swapped)
    assert config.train.optim("adam").lambda_rank == 0.0


def test_stage_rpn_trains_the_rpn_and_keeps_the_3d_branch(tiny_root: Path, tmp_path: Path):
    common, joint = tiny_joint_run(tiny_root, tmp_path)
    cont = tmp_path / "rpn"
    args = [*common, "--out", str(cont), "--stage", "rpn", "--init", str(joint / "best.pt")]
    assert main([*args, "--max-steps", "2", "--lr", "5e-4"]) == 0
    init = torch.load(joint / "best.pt", weights_only=False)["model"]
    got = torch.load(cont / "last.pt", weights_only=False)
    rpn = [k for k in init if k.startswith("rpn.") and init[k].dtype.is_floating_point]
    s3 = [k for k in init if k.startswith("siamese3d.")]
    assert s3 and all(torch.equal(init[k], got["model"][k]) for k in s3)
    assert any(not torch.equal(init[k], got["model"][k]) for k in rpn)
    assert got["meta"]["stage"] == "rpn" and got["meta"]["lr"] == 5e-4
    assert got["meta"]["init_from"]["meta"]["stage"] == "joint"
    assert got["meta"]["stream_offset"] == 0
    epoch = json.loads((cont / "epochs.jsonl").read_text().splitlines()[0])
    assert "val_top16_recall50" in epoch and "val_sim_pick_dist_m" not in epoch
    # A second leg goes on along the stream past the first leg's 2 batches, and a third past both.
    leg2, leg3 = tmp_path / "rpn2", tmp_path / "rpn3"
    for prev, leg in ((cont, leg2), (leg2, leg3)):
        chained = [*common, "--out", str(leg), "--stage", "rpn", "--init", str(prev / "last.pt")]
        assert main([*chained, "--max-steps", "2"]) == 0
    assert torch.load(leg2 / "last.pt", weights_only=False)["meta"]["stream_offset"] == 2
    assert torch.load(leg3 / "last.pt", weights_only=False)["meta"]["stream_offset"] == 4


def test_stage_rpn_without_init_trains_a_fresh_rpn_of_any_width(tiny_root: Path, tmp_path: Path):
    common, joint = tiny_joint_run(tiny_root, tmp_path)
    fresh = tmp_path / "fresh"
    args = [*common, "--out", str(fresh), "--stage", "rpn", "--width", "0.25", "--max-steps", "2"]
    assert main(args) == 0
    got = torch.load(fresh / "last.pt", weights_only=False)
    assert got["meta"]["init_from"] is None and got["meta"]["width"] == 0.25
    assert got["meta"]["stage"] == "rpn" and got["meta"]["stream_offset"] == 0
    joint_state = torch.load(joint / "last.pt", weights_only=False)["model"]
    # Another width: the RPN's tensors differ in shape from the width-0.125 joint run's.
    key = next(k for k in got["model"] if k.startswith("rpn.") and got["model"][k].dim() == 4)
    assert got["model"][key].shape != joint_state[key].shape


def test_evaluate_only_scores_a_checkpoint_without_training(tiny_root: Path, tmp_path: Path):
    common, joint = tiny_joint_run(tiny_root, tmp_path)
    with pytest.raises(SystemExit):
        main([*common, "--out", str(tmp_path / "bad"), "--evaluate-only"])
    ev = tmp_path / "ev"
    ckpt = joint / "best.pt"
    args = [*common, "--out", str(ev), "--evaluate-only", "--init", str(ckpt)]
    assert main(args) == 0
    report = json.loads((ev / "eval.json").read_text())
    trained = json.loads((joint / "epochs.jsonl").read_text().splitlines()[0])
    # The same validation batches as the training run's own epoch-end evaluation.
    assert report["val_loss"] == pytest.approx(trained["val_loss"], rel=1e-5)
    assert not (ev / "last.pt").exists()


def test_export_takes_the_3d_branch_of_another_checkpoint(tiny_root: Path, tmp_path: Path):
    pytest.importorskip("onnx")
    from bevtrack_train.export import main as export_main

    common, joint = tiny_joint_run(tiny_root, tmp_path)
    s3d = tmp_path / "s3d"
    args = [*common, "--out", str(s3d), "--stage", "siamese3d", "--init", str(joint / "last.pt")]
    args += ["--max-steps", "2"]
    # Other candidates than the joint run's, else its 3D branch would train to the same weights.
    assert main([*args, "--jitter-candidates", "3"]) == 0
    # s3d keeps joint's RPN, so joint's RPN + s3d's 3D branch is s3d itself.
    merged, direct, plain = tmp_path / "merged", tmp_path / "direct", tmp_path / "plain"
    ckpt = ["--checkpoint", str(joint / "last.pt")]
    assert export_main([*ckpt, "--siamese3d-from", str(s3d / "last.pt"), "--out", str(merged)]) == 0
    assert export_main(["--checkpoint", str(s3d / "last.pt"), "--out", str(direct)]) == 0
    assert export_main([*ckpt, "--out", str(plain)]) == 0
    graph = "pointnet.onnx"
    assert (merged / graph).read_bytes() == (direct / graph).read_bytes()
    assert (merged / graph).read_bytes() != (plain / graph).read_bytes()
    man = json.loads((merged / "manifest.json").read_text())
    assert man["siamese3d_from"]["meta"]["stage"] == "siamese3d"


def test_a_checkpoint_rebuilt_from_exported_graphs_holds_their_weights(
    tiny_root: Path, tmp_path: Path
):
    pytest.importorskip("onnx")
    from bevtrack_train.export import main as export_main
    from bevtrack_train.from_onnx import main as rebuild_main

    _, joint = tiny_joint_run(tiny_root, tmp_path)
    models, rebuilt = tmp_path / "models", tmp_path / "rebuilt.pt"
    assert export_main(["--checkpoint", str(joint / "last.pt"), "--out", str(models)]) == 0
    assert rebuild_main(["--models", str(models), "--out", str(rebuilt)]) == 0
    trained = torch.load(joint / "last.pt", weights_only=False)["model"]
    got = torch.load(rebuilt, weights_only=False)
    # Weights the exporter keeps as they are come back bit for bit; the backbone's and the
    # PointNet's, folded with their BatchNorms at export, come back as an equivalent network.
    kept = [
        k
        for k, v in trained.items()
        if k.startswith(("rpn.cls_", "rpn.reg_")) and v.dtype.is_floating_point
    ]
    assert len(kept) == 10 and all(torch.equal(trained[k], got["model"][k]) for k in kept)
    assert got["meta"]["width"] == 0.125
    assert got["meta"]["rebuilt_from"]["golden_max_abs_diff"] < 1e-5
    cfg = load_config()
    cfg = replace(cfg, siamese3d=replace(cfg.siamese3d, points=got["meta"]["points"]))
    original, again_net = DoubleSiamese(cfg, 0.125).eval(), DoubleSiamese(cfg, 0.125).eval()
    original.load_state_dict(trained)
    again_net.load_state_dict(got["model"])
    mp, sp = cfg.bev.model_size_px, cfg.bev.search_size_px
    mb, sb, pts = torch.rand(2, 3, mp, mp), torch.rand(2, 3, sp, sp), torch.randn(3, 50, 3)
    with torch.no_grad():
        for a, b in zip(original.rpn(mb, sb), again_net.rpn(mb, sb), strict=True):
            assert (a - b).abs().max() < 1e-5
        emb = original.siamese3d.encoder(pts) - again_net.siamese3d.encoder(pts)
        assert emb.abs().max() < 1e-5
    # Exported again, the search and PointNet graphs are the same bytes (the identity
    # BatchNorms fold exactly); the template graph's folded weights agree to rounding.
    again = tmp_path / "again"
    assert export_main(["--checkpoint", str(rebuilt), "--out", str(again)]) == 0
    for graph in ("search_rpn.onnx", "pointnet.onnx"):
        assert (again / graph).read_bytes() == (models / graph).read_bytes(), graph
    # So an export beside them can keep only what differs: the rest become links.
    linked = tmp_path / "linked"
    args = ["--checkpoint", str(rebuilt), "--out", str(linked), "--link-identical", str(models)]
    assert export_main(args) == 0
    graph = linked / "search_rpn.onnx"
    assert graph.is_symlink() and graph.resolve() == (models / "search_rpn.onnx").resolve()
    assert (linked / "golden" / "search_bev.npy").is_symlink()
    assert not (linked / "manifest.json").is_symlink()
    # Golden outputs the graphs do not reproduce are refused, naming the file.
    prob = models / "golden" / "cls_prob.npy"
    np.save(prob, np.load(prob) + np.float32(0.01))
    with pytest.raises(SystemExit) as err:
        rebuild_main(["--models", str(models), "--out", str(tmp_path / "bad.pt")])
    assert err.value.code == 2 and not (tmp_path / "bad.pt").exists()


def test_the_eager_pipeline_and_the_profiler_run_an_export(tiny_root: Path, tmp_path: Path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    import argparse

    from bevtrack_train.eager import run as eager_run
    from bevtrack_train.export import main as export_main
    from bevtrack_train.profile import graph_inputs, profile_graph

    _, joint = tiny_joint_run(tiny_root, tmp_path)
    models = tmp_path / "models"
    assert export_main(["--checkpoint", str(joint / "last.pt"), "--out", str(models)]) == 0
    args = argparse.Namespace(
        models=models, data=tiny_root, config=None, split="train", cls="Car", frames=4,
        threads=1, candidates=4,
    )  # fmt: skip
    report = eager_run(args)
    assert report["frames"] == 4 and 0 < report["p50_ms"] <= report["p99_ms"]
    feeds = graph_inputs(models, 32)
    assert feeds["pointnet.onnx"]["points"].shape == (17, 32, 3)
    prof = profile_graph(models / "search_rpn.onnx", feeds["search_rpn.onnx"], 1, 3)
    shares = {op: share for op, share, _ in prof["ops"]}
    assert "Conv" in shares and abs(sum(shares.values()) - 100.0) < 1e-6


def test_manifests_carry_no_machine_paths():
    from bevtrack_train.export import portable_paths

    meta = {
        "data": "/home/me/data/train",
        "width": 0.25,
        "init_from": {"checkpoint": "/tmp/runs/rpn/best.pt", "meta": {"data": "rel/train"}},
        "scenes": [{"data": "/x/y"}],
    }
    assert portable_paths(meta) == {
        "data": "train",
        "width": 0.25,
        "init_from": {"checkpoint": "best.pt", "meta": {"data": "train"}},
        "scenes": [{"data": "y"}],
    }
