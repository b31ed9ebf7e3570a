"""A few training steps on random rigs: both networks move, the unused window network does not, and the
weights file round-trips."""

import torch

from voxeltrack.checkpoint import load_weights
from voxeltrack.training.train import TrainConfig, save_weights, train


def test_training_steps_update_jen_and_the_cube_network_only(tmp_path):
    jen, arn, _ = load_weights()
    before = {name: p.detach().clone() for name, p in [*jen.named_parameters(), *arn.named_parameters()]}
    states = []
    cfg = TrainConfig(steps=3, seed=3, lr=1e-3, max_people=3)
    jen, arn = train({}, cfg, jen=jen, arn=arn, progress=states.append)
    assert [s.step for s in states] == [1, 2, 3]
    assert all(s.arn_coarse_mm > 0 for s in states)
    moved = {name for name, p in [*jen.named_parameters(), *arn.named_parameters()] if not torch.equal(p, before[name])}
    assert any(name.startswith("cube.") for name in moved) and any(
        not name.startswith(("cube.", "window.")) for name in moved
    )
    assert not any(name.startswith("window.") for name in moved)  # cfg.train_window is off

    path = tmp_path / "w.pt"
    save_weights(path, jen, arn, cfg, {"steps": 3})
    jen2, arn2, blob = load_weights(path)
    assert blob["info"] == {"steps": 3} and blob["train_config"]["steps"] == 3
    assert all(torch.equal(a, b) for a, b in zip(arn.state_dict().values(), arn2.state_dict().values(), strict=True))
