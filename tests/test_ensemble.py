"""An ensemble of action fields: one network whose maps are its members' mean, shipped as one checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import typer

from drivers.errors import PolicyError
from policies.action_field import ActionFieldPolicy
from policies.checkpoint import load_checkpoint, save_checkpoint
from policies.ensemble import ActionFieldEnsemble
from policies.network import ActionFieldNet, NetworkConfig
from robot_app.train_cli import export_checkpoint

CONFIG = NetworkConfig(width=64, height=48)


def _member(seed: int, config: NetworkConfig = CONFIG) -> ActionFieldNet:
    torch.manual_seed(seed)
    net = ActionFieldNet(config)
    with torch.no_grad():  # batch-norm statistics of their own, so the members' maps differ
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.normal_(0, 0.2)
                module.running_var.uniform_(0.5, 2.0)
    return net.eval()


def _saved(tmp_path, seed: int, config: NetworkConfig = CONFIG):
    path = tmp_path / f"member{seed}.pt"
    save_checkpoint(path, _member(seed, config), {"data": {"samples": 100 + seed}, "train_config": {"seed": seed}})
    return path


def test_an_ensembles_maps_are_its_members_mean_through_the_checkpoint_and_the_policy(tmp_path):
    members = [_member(0), _member(1)]
    ensemble = ActionFieldEnsemble(members).eval()
    x = torch.randint(0, 256, (1, 3, 48, 64), dtype=torch.uint8)
    with torch.no_grad():
        outs = [m(x) for m in members]
        mean = ensemble(x)
    assert not torch.allclose(outs[0]["score"], outs[1]["score"], atol=1e-3)
    for key in ("score", "sin", "cos", "distance_px"):
        assert torch.allclose(mean[key], (outs[0][key] + outs[1][key]) / 2, atol=1e-6)

    path = tmp_path / "ensemble.pt"
    save_checkpoint(path, ensemble)
    loaded, payload = load_checkpoint(path, kind="action_field")
    assert payload["members"] == 2 and isinstance(loaded, ActionFieldEnsemble)
    with torch.no_grad():
        assert torch.allclose(loaded(x)["score"], mean["score"], atol=1e-6)

    # The policy's mirror average commutes with the members' mean: its maps are the mean of the members' policies.
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    ensemble_maps = ActionFieldPolicy.from_checkpoint(path).maps(rgb)
    member_maps = [ActionFieldPolicy(m).maps(rgb) for m in members]
    for key in ("score", "sin", "cos", "distance_px"):
        assert np.allclose(ensemble_maps[key], (member_maps[0][key] + member_maps[1][key]) / 2, atol=1e-5)


def test_an_ensemble_runs_alike_on_openvino(tmp_path):
    pytest.importorskip("openvino")
    path = tmp_path / "ensemble.pt"
    save_checkpoint(path, ActionFieldEnsemble([_member(0), _member(1)]).eval())
    rgb = np.random.default_rng(1).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    torch_maps = ActionFieldPolicy.from_checkpoint(path).maps(rgb)
    openvino_maps = ActionFieldPolicy.from_checkpoint(path, backend="openvino", precision="f32").maps(rgb)
    assert np.allclose(torch_maps["score"], openvino_maps["score"], atol=1e-3)


def test_export_checkpoint_of_several_runs_ships_their_ensemble_and_refuses_what_cannot_be_one(tmp_path):
    first, second = _saved(tmp_path, 0), _saved(tmp_path, 1)
    shipped = tmp_path / "ship" / "ensemble.pt"
    export_checkpoint(sources=[first, second], dest=shipped, eval_dir=None)
    net, payload = load_checkpoint(shipped)
    assert isinstance(net, ActionFieldEnsemble) and len(net.members) == 2
    assert payload["model"]["members.1.encoder.conv1.weight"].dtype == torch.float16
    assert [m["samples"] for m in payload["extra"]["ensemble_of"]] == [100, 101]
    card = (tmp_path / "ship" / "ensemble.md").read_text()
    assert f"{first} + {second}" in card and "The mean of 2 action fields" in card
    assert f"`{second}`: training seed 1, 101 labelled pulls" in card

    other_size = _saved(tmp_path, 2, NetworkConfig(width=32, height=24))
    with pytest.raises(typer.BadParameter, match="another network config"):
        export_checkpoint(sources=[first, other_size], dest=tmp_path / "bad.pt", eval_dir=None)
    with pytest.raises(typer.BadParameter, match="single action-field checkpoints"):
        export_checkpoint(sources=[shipped, first], dest=tmp_path / "bad.pt", eval_dir=None)
    assert not (tmp_path / "bad.pt").exists()


def test_an_ensemble_needs_two_members():
    with pytest.raises(PolicyError, match="at least two"):
        ActionFieldEnsemble([_member(0)])
