import csv
import fcntl
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from equivreg.errors import CheckpointError, InputError
from equivreg.models import DECODER_PRESETS, ENCODER_PRESETS, DecoderConfig, EncoderConfig, EquivRegModel, LocalConfig, load_checkpoint, load_model
from equivreg.nn import assert_equivariant
from equivreg.train import load_config, occupancy_loss, registration_loss, train, turn_loss
from equivreg.train.config import CONFIG_DIR

F64 = torch.float64
REPO = Path(__file__).resolve().parents[2]


def tiny_config(tmp_path: Path, *, steps=(8, 8), checkpoint_every=4, extra="") -> Path:
    path = tmp_path / "cfg.toml"
    path.write_text(textwrap.dedent(f"""
        preset = "tiny"
        run_dir = "{tmp_path / 'run'}"
        checkpoint_every = {checkpoint_every}
        threads = 1
        [data]
        sources = ["procedural:10"]
        val_fraction = 0.2
        workers = 0
        [val]
        every = 1000
        shapes = 2
        points = 128
        [stage1]
        steps = {steps[0]}
        batch_size = 4
        points = [100, 128]
        queries = 128
        [stage2]
        steps = {steps[1]}
        batch_size = 2
        points = [64, 128]
        queries = 64
        registration_weight = 1.0
    """) + extra)
    return path


@pytest.mark.parametrize("kind", ["cbn", "simple"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_decoder_is_rotation_invariant(kind, dtype):
    model = EquivRegModel(EncoderConfig(hidden=16, c_dim=8, k=8), DecoderConfig(hidden=32, kind=kind)).eval()
    cloud, queries = torch.randn(2, 80, 3, dtype=F64), torch.randn(2, 40, 3, dtype=F64)
    model = model.to(dtype)

    def logits(x):
        return model.occupancy_logits(x[:, 80:], model.encode(x[:, :80]))

    assert_equivariant(logits, torch.cat([cloud, queries], dim=1), in_vector_dim=-1, out_vector_dim=None, dtype=dtype)


def test_balanced_occupancy_loss_weighs_the_rare_occupied_queries_as_much_as_the_empty_ones():
    # 1 occupied query in 20, every logit at -3 ("all empty"): the plain mean barely charges the miss
    labels = torch.zeros(2, 20)
    labels[:, 0] = 1.0
    logits = torch.full((2, 20), -3.0)
    bce = torch.nn.functional.softplus  # BCE of a logit x: softplus(-x) if occupied, softplus(x) if empty
    expected = 0.5 * (bce(torch.tensor(3.0)) + bce(torch.tensor(-3.0)))
    assert torch.allclose(occupancy_loss(logits, labels, balanced=True), expected)
    assert occupancy_loss(logits, labels, balanced=True) > 5 * occupancy_loss(logits, labels)
    # all queries of one kind: the mean of that kind alone
    assert torch.allclose(occupancy_loss(logits, torch.zeros(2, 20), balanced=True), occupancy_loss(logits, torch.zeros(2, 20)))


def test_registration_loss_gradients_stay_finite_for_close_singular_values():
    base = torch.linalg.qr(torch.randn(8, 3, dtype=F64))[0]  # orthonormal columns: s1 = s2 = s3
    q_s = (base.expand(3, 8, 3) + 1e-10 * torch.randn(3, 8, 3, dtype=F64)).requires_grad_(True)
    R = torch.linalg.qr(torch.randn(3, 3, 3, dtype=F64))[0]
    R = R * torch.det(R).view(-1, 1, 1)
    loss, alignment = registration_loss(q_s, (q_s @ R.transpose(-1, -2)).detach(), R)
    loss.backward()
    assert torch.isfinite(q_s.grad).all() and float(loss.detach()) < 1e-12
    assert alignment.singular_values.shape == (3, 3)


def test_turn_loss_rewards_features_that_tell_the_turns_about_the_axes_from_the_truth():
    """Features that turn with the cloud but are blind to its near-symmetries (every vector along one
    principal axis: a half turn about it leaves them) score worse than features off the axes; the loss is
    invariant to the frame the pair is given in."""
    from equivreg.geometry import random_rotation

    g = torch.Generator().manual_seed(0)
    P = torch.randn(4, 200, 3, generator=g, dtype=F64) * torch.tensor([3.0, 2.0, 1.0], dtype=F64)  # axes: x, y, z
    R = random_rotation(4, 180.0, generator=g).to(F64)
    blind = torch.randn(4, 8, 1, generator=g, dtype=F64) * torch.tensor([1.0, 0.0, 0.0], dtype=F64)  # along x only
    seeing = torch.randn(4, 8, 3, generator=g, dtype=F64)
    loss = {name: turn_loss(q, q @ R.transpose(1, 2), R, P) for name, q in (("blind", blind), ("seeing", seeing))}
    assert loss["seeing"] < 0.05 < loss["blind"]
    T = random_rotation(4, 180.0, generator=g).to(F64)  # the same pair, turned as a whole
    turned = turn_loss(seeing @ T.transpose(1, 2), seeing @ R.transpose(1, 2) @ T.transpose(1, 2), T @ R @ T.transpose(1, 2),
                       P @ T.transpose(1, 2))
    assert torch.allclose(turned, loss["seeing"], rtol=1e-9)
    q = seeing.clone().requires_grad_()
    turn_loss(q, seeing @ R.transpose(1, 2) + 0.3, R, P).backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0


def test_a_stage_with_the_turn_term_logs_it(tmp_path):
    cfg = load_config(tiny_config(tmp_path, steps=(0, 3), extra="turn_weight = 0.5\n"))
    train(cfg, progress=False)
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(float(r["turn_loss"]) > 0 for r in rows)


def test_a_descriptor_stage_trains_the_descriptors_alone(tmp_path):
    text = tiny_config(tmp_path, steps=(0, 3)).read_text().replace("threads = 1", "threads = 1\ndescriptors = true")
    (tmp_path / "cfg.toml").write_text(text.replace(
        "registration_weight = 1.0", "registration_weight = 0.0\noccupancy_weight = 0.0\ndescriptor_weight = 1.0\ncrop = 0.7").replace(
        "points = [64, 128]", "points = [600, 600]"))  # dense enough for seen points (MATCH_POSITIVE)
    cfg = load_config(tmp_path / "cfg.toml")
    torch.manual_seed(cfg.seed)  # the trainer's initial weights
    start = EquivRegModel(ENCODER_PRESETS["tiny"], DECODER_PRESETS["tiny"], local=LocalConfig()).state_dict()
    train(cfg, progress=False)
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and all(float(r["descriptor_loss"]) > 0 and r["registration_loss"] == "" for r in rows)
    done = load_checkpoint(tmp_path / "run" / "last.pt").state_dict()
    assert all(torch.equal(start[k], done[k]) for k in start if not k.startswith("local."))  # the encoder was not run
    assert not all(torch.equal(start[k], done[k]) for k in start if k.startswith("local."))


def test_shipped_configs_load_and_bad_configs_are_refused(tmp_path):
    names = sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))
    assert {"tiny", "small", "small-7scenes", "paper-gpu"} <= set(names)
    for name in names:
        cfg = load_config(name)
        assert cfg.total_steps > 0
    assert load_config("small").stage2.points == (400, 1200)
    (tmp_path / "a.yaml").write_text("preset: tiny\nstage1:\n  steps: 3\n")
    assert load_config(tmp_path / "a.yaml").stage1.steps == 3
    refused = {  # file text -> the error it must give
        "preset = 'tiny'\n[stage1]\nstep = 3\n": "unknown settings \\['step'\\]",
        "preset = \n": "cannot parse",
        "preset = 'tiny'\ncheckpoint_every = 0\n": "checkpoint_every",
        "preset = 'tiny'\n[stage1]\nsteps = 5\nregistration_weight = 1.0\n": "occupancy only",
        "preset = 'tiny'\n[stage2]\ndescriptor_weight = 1.0\n": "needs descriptors = true",
        "preset = 'tiny'\ndescriptors = true\n[stage3]\nsteps = 5\noccupancy_weight = 0.0\ndescriptor_weight = 1.0\n": "no point correspondences",
    }
    for i, (text, match) in enumerate(refused.items()):
        (tmp_path / f"bad{i}.toml").write_text(text)
        with pytest.raises(InputError, match=match):
            load_config(tmp_path / f"bad{i}.toml")
    with pytest.raises(InputError, match="no such config"):
        load_config("nonexistent")
    (tmp_path / "f.yaml").write_text("preset: tiny\nval:\n")  # an empty section keeps the defaults
    assert load_config(tmp_path / "f.yaml").val.every == 500


def test_two_stages_train_and_write_checkpoints(tmp_path):
    cfg = load_config(tiny_config(tmp_path))
    result = train(cfg, progress=False)
    run = tmp_path / "run"
    assert result["step"] == 16 and result["best"]["stage"] == 2
    rows = (run / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("step,stage,loss") and len(rows) == 17
    assert any((run / "tb").iterdir())
    model = load_checkpoint(run / "best.pt")
    assert model.trained and model.decoder is not None
    assert load_model(run / "last.pt").encoder_config == model.encoder_config
    # the checkpoint carries the run's state, loadable without running code
    payload = torch.load(run / "last.pt", weights_only=True)
    assert payload["step"] == 16 and "optimizer" in payload and payload["config"]["preset"] == "tiny"
    again = train(cfg, progress=False)  # finished: resumes at the end, trains nothing
    assert again["step"] == 16


def _final_weights(run_dir: Path) -> dict:
    return torch.load(run_dir / "last.pt", weights_only=True)["state_dict"]


def test_sigkill_and_resume_gives_the_same_weights(tmp_path):
    straight = tmp_path / "straight"
    straight.mkdir()
    train(load_config(tiny_config(straight, steps=(12, 12))), progress=False)

    killed = tmp_path / "killed"
    killed.mkdir()
    cfg_path = tiny_config(killed, steps=(12, 12))
    cmd = [sys.executable, "-m", "equivreg", "train", "--config", str(cfg_path), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = killed / "run" / "metrics.csv"
    deadline = time.time() + 240
    while time.time() < deadline:  # kill mid-way, past a checkpoint (every 4 steps)
        if metrics.exists() and len(metrics.read_text().splitlines()) > 1 + 9:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    state = torch.load(killed / "run" / "last.pt", weights_only=True)
    assert 4 <= state["step"] < 24  # killed mid-run, after a checkpoint
    subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
    resumed = torch.load(killed / "run" / "last.pt", weights_only=True)
    assert resumed["step"] == 24
    rows = [r.split(",")[0] for r in metrics.read_text().splitlines()[1:]]
    assert rows == [str(i) for i in range(1, 25)]  # no step lost or logged twice
    for (k, a), b in zip(_final_weights(straight / "run").items(), _final_weights(killed / "run").values()):
        assert torch.allclose(a, b, atol=1e-5), k  # step, optimiser and RNG state continued exactly


def test_incompatible_resume_is_refused(tmp_path):
    cfg = load_config(tiny_config(tmp_path, steps=(2, 0)))
    train(cfg, progress=False)
    other = load_config(tiny_config(tmp_path, steps=(2, 0)), {"preset": "small"})
    with pytest.raises(CheckpointError, match="preset 'tiny'"):
        train(other, progress=False)
    stage1_noisier = load_config(tiny_config(tmp_path, steps=(2, 0)), {"stage1": {"steps": 2, "batch_size": 4,
                                 "points": [100, 128], "queries": 128, "noise": 0.05}})
    with pytest.raises(CheckpointError, match="other stage1 settings"):  # a started stage's data would change
        train(stage1_noisier, progress=False)
    # fine-tuning from weights of another architecture is refused with a clear error
    (tmp_path / "x").mkdir()
    fresh = load_config(tiny_config(tmp_path / "x", steps=(2, 0)), {"init_from": "init:small"})
    with pytest.raises(CheckpointError, match="architecture"):
        train(fresh, progress=False)
    # ...but other neighbourhoods on the same weights are a fine-tune (tiny -> tiny-kernel)
    (tmp_path / "y").mkdir()
    hood = load_config(tiny_config(tmp_path / "y", steps=(0, 1)), {"init_from": "tiny", "preset": "tiny-kernel"})
    assert train(hood, progress=False)["step"] == 1
    (tmp_path / "run" / "last.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot resume from it"):
        train(cfg, progress=False)


def test_a_run_can_grow_its_current_stage_and_change_later_ones(tmp_path):
    first = load_config(tiny_config(tmp_path, steps=(3, 0)))
    assert train(first, progress=False)["step"] == 3
    # stage 1 grows and stage 2 (not started) gets other settings and a cosine schedule: resumes
    grown = load_config(tiny_config(tmp_path, steps=(5, 4), extra="lr = 1e-3\nlr_min = 1e-4\n"))
    assert train(grown, progress=False)["step"] == 9
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == list(range(1, 10))
    lrs = [float(r["lr"]) for r in rows[5:]]
    assert lrs[0] == pytest.approx(1e-3) and lrs == sorted(lrs, reverse=True) and lrs[-1] > 1e-4
    # stage 2 has started: moving stage 1's end, or shrinking stage 2 below its steps done, is refused
    for steps in ((6, 4), (5, 3)):
        with pytest.raises(CheckpointError, match="other stage"):
            train(load_config(tiny_config(tmp_path, steps=steps, extra="lr = 1e-3\nlr_min = 1e-4\n")), progress=False)


def test_cosine_learning_rate():
    from equivreg.train.config import StageConfig

    stage = StageConfig(steps=10, lr=1e-3, lr_min=1e-5)
    assert stage.learning_rate(0) == pytest.approx(1e-3)
    assert stage.learning_rate(5) == pytest.approx(0.5 * (1e-3 + 1e-5))
    assert stage.learning_rate(10) == pytest.approx(1e-5)
    assert StageConfig(steps=10, lr=1e-3).learning_rate(7) == 1e-3
    with pytest.raises(InputError, match="lr_min"):
        StageConfig(steps=10, lr=1e-3, lr_min=1e-2)


def test_ddp_two_cpu_processes_stay_in_sync(tmp_path):
    cfg_path = tiny_config(tmp_path, steps=(4, 4), checkpoint_every=100)
    script = tmp_path / "ddp.py"
    script.write_text(textwrap.dedent(f"""
        import gc, json, torch, torch.distributed as dist
        from equivreg.train import load_config
        from equivreg.train.trainer import Trainer
        t = Trainer(load_config({str(cfg_path)!r}), progress=False)
        t.run()
        flat = torch.cat([p.detach().flatten() for p in t.model.parameters()])
        del t  # the DDP reducer must go before the process group (else gloo may abort at exit)
        gc.collect()
        out = [None] * dist.get_world_size()
        dist.all_gather_object(out, [float(flat.sum()), float(flat.abs().sum()), flat[:5].tolist()])
        if dist.get_rank() == 0:
            open({str(tmp_path / 'sums.json')!r}, "w").write(json.dumps(out))
        dist.destroy_process_group()
        # Skip the interpreter's teardown, the likely place of a rank-0 abort under load ("terminate called
        # without an active exception": once in a clean clone's make test, 2026-12-18, passing alone 3 of 3).
        import os, sys
        sys.stdout.flush(); sys.stderr.flush()
        os._exit(0)
    """))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with socket.socket() as sock:  # a free port for the rendezvous
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
         "--master_port", str(port), str(script)],
        cwd=REPO, env=env, timeout=300, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    sums = json.loads((tmp_path / "sums.json").read_text())
    assert len(sums) == 2 and sums[0] == sums[1]  # identical parameters after DDP steps
    assert torch.load(tmp_path / "run" / "last.pt", weights_only=True)["step"] == 8


def test_a_run_folder_in_use_or_in_the_way_is_refused(tmp_path, capsys):
    from equivreg.cli import main

    cfg = load_config(tiny_config(tmp_path, steps=(1, 0)))
    run = tmp_path / "run"
    run.mkdir()
    with open(run / ".lock", "w") as held:  # another train holds the folder
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("4242\n")
        held.flush()
        with pytest.raises(InputError, match=f"^{run} is in use by another equivreg train \\(pid 4242\\)$"):
            train(cfg, progress=False)
        assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing read or written
    assert train(cfg, progress=False)["step"] == 1  # released with its holder
    assert train(cfg, progress=False)["step"] == 1  # and by a finished train
    in_the_way = tmp_path / "file"
    in_the_way.write_text("x")
    assert main(["train", "--config", str(tiny_config(tmp_path, steps=(1, 0))), "--run-dir", str(in_the_way), "--no-progress"]) == 2
    assert capsys.readouterr().err == f"equivreg: error: {in_the_way}: cannot use it as the run folder (it is a file)\n"


def test_non_finite_weights_are_refused_naming_file_and_parameter(tmp_path):
    cfg = load_config(tiny_config(tmp_path, steps=(1, 0)))
    train(cfg, progress=False)
    last = tmp_path / "run" / "last.pt"
    payload = torch.load(last, weights_only=True)
    name = list(payload["state_dict"])[3]
    payload["state_dict"][name].view(-1)[0] = float("nan")
    torch.save(payload, last)
    with pytest.raises(CheckpointError, match=f"^{last}: weight {name} holds NaN or Inf"):
        train(load_config(tiny_config(tmp_path, steps=(2, 0))), progress=False)
    with pytest.raises(CheckpointError, match=f"^{last}: weight {name} holds NaN or Inf"):
        load_model(last)


def test_metrics_rewrite_on_resume_is_atomic_and_drops_stray_lines(tmp_path, monkeypatch):
    train(load_config(tiny_config(tmp_path, steps=(3, 0))), progress=False)
    metrics = tmp_path / "run" / "metrics.csv"
    with open(metrics, "a") as f:
        f.write("step,stage,loss\n")  # a stray line, as two writers at once leave
    before = metrics.read_text()
    grown = load_config(tiny_config(tmp_path, steps=(4, 0)))

    def killed(self, rows):
        raise KeyboardInterrupt  # a kill in the middle of the rewrite

    with monkeypatch.context() as patch:
        patch.setattr(csv.DictWriter, "writerows", killed)
        with pytest.raises(KeyboardInterrupt):
            train(grown, progress=False)
    assert metrics.read_text() == before  # the old file stays whole
    assert sorted(p.name for p in metrics.parent.glob("*.csv*")) == ["metrics.csv"]
    assert train(grown, progress=False)["step"] == 4
    with open(metrics, newline="") as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["1", "2", "3", "4"]
