"""bench/average_checkpoints.py: a weight average of checkpoints of one network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from bench.average_checkpoints import average_payloads, parse_weights
from policies.checkpoint import load_checkpoint, read_payload, save_checkpoint
from policies.inference import file_digest
from policies.network import ActionFieldNet, NetworkConfig
from robot_app.train_cli import export_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def _payload(value: float, network: dict | None = None) -> dict:
    model = {"conv.weight": torch.full((2, 2), value, dtype=torch.float16),
             "bn.num_batches_tracked": torch.tensor(int(value * 10))}
    return {"format": 1, "kind": "action_field", "network": network or {"width": 128}, "model": model,
            "extra": {"epoch": int(value)}, "optimizer": {"state": {}}}


def test_the_average_weighs_each_floating_tensor_and_keeps_the_last_ones_metadata():
    out = average_payloads([_payload(1.0), _payload(3.0)], [0.75, 0.25], ["a.pt", "b.pt"])
    assert torch.allclose(out["model"]["conv.weight"].float(), torch.full((2, 2), 1.5))
    assert out["model"]["conv.weight"].dtype == torch.float16
    assert int(out["model"]["bn.num_batches_tracked"]) == 30
    assert out["extra"]["epoch"] == 3 and "optimizer" not in out
    assert [(m["from"], m["share"]) for m in out["extra"]["averaged_from"]] == [("a.pt", 0.75), ("b.pt", 0.25)]


def test_several_checkpoints_are_averaged_equally_by_default():
    payloads = [_payload(v) for v in (1.0, 2.0, 3.0, 6.0)]
    out = average_payloads(payloads, parse_weights(None, len(payloads)), ["a", "b", "c", "d"])
    assert torch.allclose(out["model"]["conv.weight"].float(), torch.full((2, 2), 3.0))


def test_checkpoints_of_different_networks_are_refused():
    with pytest.raises(ValueError, match="network configuration"):
        average_payloads([_payload(1.0), _payload(2.0), _payload(3.0, network={"width": 64})], [0.3, 0.3, 0.4],
                         ["a", "b", "c"])


@pytest.mark.parametrize("text", ["0.5", "0.5,0.6", "1.5,-0.5", "half,half"])
def test_weights_that_do_not_give_each_checkpoint_a_share_summing_to_one_are_refused(text: str):
    with pytest.raises(ValueError, match="sum to 1"):
        parse_weights(text, 2)


def _training_run(folder: Path, seed: int) -> Path:
    torch.manual_seed(seed)
    folder.mkdir(parents=True)
    (folder / "loss_curves.csv").write_text(f"epoch,seed\n0,{seed}\n")
    path = folder / "last.pt"
    save_checkpoint(path, ActionFieldNet(NetworkConfig(width=64, height=48)).eval(),
                    {"data": {"samples": 100 + seed}, "init_from": "shipped.pt",
                     "train_config": {"seed": seed, "loss": {"lambda_rank": 1.0}}})
    return path


def test_an_exported_weight_average_names_its_members_and_carries_the_last_members_figures(tmp_path):
    first, second = _training_run(tmp_path / "run0", 0), _training_run(tmp_path / "run1", 1)
    soup = tmp_path / "soup" / "last.pt"
    subprocess.run([sys.executable, str(ROOT / "bench" / "average_checkpoints.py"), "--from", str(first),
                    "--from", str(second), "--weights", "0.25,0.75", "--out", str(soup)], check=True, cwd=ROOT)
    members = [read_payload(p)["model"] for p in (first, second)]
    averaged = read_payload(soup)["model"]
    name = next(k for k, v in averaged.items() if v.is_floating_point() and not torch.equal(members[0][k], members[1][k]))
    assert torch.allclose(averaged[name], 0.25 * members[0][name] + 0.75 * members[1][name], atol=1e-6)

    # The members started from a shipped file that the soup now replaces: the card must say which weights those were.
    shipped = tmp_path / "ship" / "soup.pt"
    export_checkpoint(sources=[first], dest=shipped, eval_dir=None)
    start_digest = file_digest(shipped)
    export_checkpoint(sources=[soup], dest=shipped, eval_dir=None)
    export_checkpoint(sources=[soup], dest=shipped, eval_dir=None)  # exported again: still names the first file
    _, payload = load_checkpoint(shipped)
    assert [m["seed"] for m in payload["extra"]["averaged_from"]] == [0, 1]
    assert payload["extra"]["replaces"] == {"sha256": start_digest, "exported_from": str(first)}
    card = (tmp_path / "ship" / "soup.md").read_text()
    assert f"replaced an earlier one (sha256 {start_digest}, exported from `{first}`)" in card
    assert "## Weight average" in card and "mean of 2 fine-tunes" in card
    assert f"`{second}`: share 0.750, training seed 1, listwise weight 1.0, 101 labelled pulls" in card
    # The soup's folder has no figures of its own: the card's training section is run 1's, so are its figures.
    assert (tmp_path / "ship" / "soup_training" / "loss_curves.csv").read_text().endswith("0,1\n")
