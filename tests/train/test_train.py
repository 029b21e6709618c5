import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from elsd_cli.app import app
from elsd_core.model.checkpoint import load_model
from elsd_core.train.config import load_train_config
from elsd_core.train.loop import Trainer, learning_rate

TINY = [
    "model.input_size=64",
    "data.train_length=8",
    "data.val_length=2",
    "optim.batch_size=2",
    "optim.epochs=2",
    "data.workers=0",
    "log_every=1",
]


def test_config_overrides_and_errors():
    cfg = load_train_config("synthetic-tiny", TINY + ["optim.milestones=[1]"])
    assert cfg.model.name == "tiny" and cfg.model.input_size == 64 and cfg.optim.batch_size == 2
    assert learning_rate(cfg, 0) == pytest.approx(1e-3)
    assert learning_rate(cfg, 1) == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="unknown key"):
        load_train_config("synthetic-tiny", ["optim.nope=1"])
    with pytest.raises(ValueError, match="no config file or preset"):
        load_train_config("no-such-preset")


def test_config_values_are_typed(tmp_path):
    # YAML reads 1e-4 (no dot) as a string: a float field takes it as a number, from an
    # override as from a file.
    cfg = load_train_config("synthetic-tiny", ["optim.lr=1e-4", "optim.epochs=3"])
    assert cfg.optim.lr == 1e-4 and isinstance(cfg.optim.lr, float)
    (tmp_path / "c.yaml").write_text("model: {preset: tiny}\noptim: {lr: 3e-4, weight_decay: 0}\n")
    cfg = load_train_config(tmp_path / "c.yaml")
    assert cfg.optim.lr == 3e-4 and cfg.optim.weight_decay == 0.0
    for bad, what in [
        ("optim.lr=fast", "expected a number"),
        ("optim.epochs=2.5", "expected an integer"),
        ("data.flips=1", "expected true or false"),
    ]:
        with pytest.raises(ValueError, match=what):
            load_train_config("synthetic-tiny", [bad])


def test_resume_continues_exactly(tmp_path):
    cfg = load_train_config("synthetic-tiny", TINY)
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.fit()
    assert full.state.global_step == 8 and len(full.state.history) == 8

    part = Trainer(cfg, tmp_path / "part", progress=False)
    part.fit(max_steps=3)  # stops mid-epoch and writes last.pt
    assert part.state.global_step == 3
    resumed = Trainer(cfg, tmp_path / "part", resume=True, progress=False)
    assert resumed.state.step_in_epoch == 3
    resumed.fit()
    np.testing.assert_allclose(resumed.state.history, full.state.history, rtol=1e-5)
    for name in ("config.yaml", "metrics.jsonl", "last.pt", "best.pt", "curves.png"):
        assert (tmp_path / "full" / name).is_file(), name
    # The checkpoint is a model file too.
    _model, mcfg, blob = load_model(tmp_path / "full" / "last.pt")
    assert mcfg == cfg.model and blob["state"]["epoch"] == 2
    rows = [json.loads(l) for l in (tmp_path / "full" / "metrics.jsonl").read_text().splitlines()]
    assert any("val_sAP10" in r for r in rows) and any("desc_static" in r for r in rows)


def test_cli_train_smoke_and_errors(tmp_path):
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "train",
            "synthetic-tiny",
            *TINY,
            "--run-dir",
            str(tmp_path / "r"),
            "--max-steps",
            "1",
            "--no-progress",
            "--device",
            "cpu",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "r" / "last.pt").is_file()
    res = runner.invoke(app, ["train", "synthetic-tiny", "optim.bogus=3", "--run-dir", str(tmp_path / "x")])
    assert res.exit_code == 2 and "unknown key" in res.output
    res = runner.invoke(app, ["train", "synthetic-tiny", "--resume", "--run-dir", str(tmp_path / "none")])
    assert res.exit_code == 2 and "nothing to resume" in res.output


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_with_gloo(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(_free_port()),
        "-m",
        "elsd_cli",
        "train",
        "synthetic-tiny",
        *TINY,
        "--run-dir",
        str(tmp_path / "ddp"),
        "--device",
        "cpu",
        "--no-progress",
        "--max-steps",
        "2",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [json.loads(l) for l in (tmp_path / "ddp" / "metrics.jsonl").read_text().splitlines()]
    assert rows and all(r["world_size"] == 2 for r in rows if "world_size" in r)
    model, _, blob = load_model(tmp_path / "ddp" / "last.pt")
    assert blob["state"]["global_step"] == 2
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_train_on_wireframe_format_folder(tmp_path):
    """A Wireframe-format folder (here written by the synthetic engine) trains and resumes."""
    from elsd_core.data.synthetic.writers import write_wireframe

    write_wireframe(tmp_path / "wf", n=6, size=64, seed=1, val_fraction=0.34)
    cfg = load_train_config(
        "synthetic-tiny", TINY + ["data.dataset=wireframe", f"data.root={tmp_path / 'wf'}", "optim.epochs=1"]
    )
    tr = Trainer(cfg, tmp_path / "run", progress=False)
    st = tr.fit()
    assert st.epoch == 1 and st.global_step == len(tr.train_set) // 2
    with pytest.raises(ValueError, match="unknown training dataset"):
        Trainer(load_train_config("synthetic-tiny", TINY + ["data.dataset=nosuch"]), tmp_path / "bad", progress=False)


def test_descriptor_phase_trains_only_the_descriptor_branch(tmp_path):
    cfg = load_train_config("synthetic-tiny", TINY + ["optim.epochs=1"])
    first = Trainer(cfg, tmp_path / "a", progress=False)
    first.fit(max_steps=1)
    cfg2 = load_train_config(
        "synthetic-tiny", TINY + ["optim.epochs=1", "train_parts=descriptor", f"init_from={tmp_path / 'a' / 'last.pt'}"]
    )
    second = Trainer(cfg2, tmp_path / "b", progress=False)
    before = {k: v.clone() for k, v in second.model.state_dict().items()}
    second.fit(max_steps=2)
    after = second.model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith(("descriptor.", "pooling.")) for k in changed), changed
    # It started from the first run's weights.
    torch.testing.assert_close(before["midpoint.up.weight"], first.model.state_dict()["midpoint.up.weight"])
    # init_skip leaves the named parts freshly initialised.
    cfg3 = load_train_config(
        "synthetic-tiny", TINY + [f"init_from={tmp_path / 'a' / 'last.pt'}", "init_skip=[pooling.]", "data.seed=5"]
    )
    third = Trainer(cfg3, tmp_path / "c", progress=False)
    first_state = first.model.state_dict()
    assert not torch.equal(third.model.state_dict()["pooling.fc.weight"], first_state["pooling.fc.weight"])
    torch.testing.assert_close(third.model.state_dict()["midpoint.up.weight"], first_state["midpoint.up.weight"])


def test_heads_phase_keeps_an_mlsd_backbone(tmp_path):
    """train_parts=heads on the mbv2 network started from M-LSD weights (written here in
    the public layout): the backbone, its BatchNorm statistics included, stays as loaded."""
    from elsd_core.model.mlsd import MLSDNet
    from tests.peers.test_mlsd import public_layout

    torch.manual_seed(1)
    mlsd = MLSDNet()
    torch.save(public_layout(mlsd), tmp_path / "m.pth")
    cfg = load_train_config(
        "synthetic-tiny",
        TINY
        + [
            "model.preset=mbv2",
            "model.keep_aspect=false",
            "optim.epochs=1",
            "train_parts=heads",
            f"init_backbone={tmp_path / 'm.pth'}",
        ],
    )
    tr = Trainer(cfg, tmp_path / "run", progress=False)
    teacher = mlsd.state_dict()
    loaded = tr.model.backbone.state_dict()
    torch.testing.assert_close(loaded["encoder.features.0.0.weight"], teacher["encoder.features.0.0.weight"])
    before = {k: v.clone() for k, v in tr.model.state_dict().items()}
    tr.fit(max_steps=2)
    after = tr.model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert any(k.startswith("midpoint.") for k in changed), changed
    assert not any(k.startswith("backbone.") for k in changed), changed
    with pytest.raises(ValueError, match="train_parts must be one of"):
        Trainer(load_train_config("synthetic-tiny", TINY + ["train_parts=backbone"]), tmp_path / "bad", progress=False)


def test_sigterm_saves_last_and_resumes(tmp_path, monkeypatch):
    """A SIGTERM mid-epoch (a scheduler or `kill`) saves last.pt where the run stood."""
    import signal

    cfg = load_train_config("synthetic-tiny", TINY)
    trainer = Trainer(cfg, tmp_path / "r", progress=False)
    real, calls = trainer.step_losses, []

    def step_then_kill(batch, epoch):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(batch, epoch)

    monkeypatch.setattr(trainer, "step_losses", step_then_kill)
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        trainer.fit()
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is restored
    resumed = Trainer(cfg, tmp_path / "r", resume=True, progress=False)
    assert resumed.state.global_step == 2 and resumed.state.step_in_epoch == 2


def test_no_progress_prints_one_line_per_epoch_and_epochs_agree_in_metrics(tmp_path):
    """--no-progress: a line per epoch on stderr; in metrics.jsonl a training step and the
    validation after its epoch carry the same epoch number (from 1)."""
    runner = CliRunner()
    res = runner.invoke(
        app, ["train", "synthetic-tiny", *TINY, "--run-dir", str(tmp_path / "r"), "--no-progress", "--device", "cpu"]
    )
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("epoch ")]
    assert [ln.split(":")[0] for ln in lines] == ["epoch 1/2", "epoch 2/2"], res.stderr
    assert "loss" in lines[0] and "val sAP10" in lines[0]
    rows = [json.loads(ln) for ln in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in rows if "total" in r]
    val = [r for r in rows if "val_sAP10" in r]
    assert [r["epoch"] for r in train] == [1] * 4 + [2] * 4
    assert [r["epoch"] for r in val] == [1, 2]
    assert max(r["step"] for r in train if r["epoch"] == 1) == val[0]["step"]
