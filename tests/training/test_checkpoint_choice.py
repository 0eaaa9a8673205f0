"""The checkpoint a run hands out: the latest, unless an earlier one, picked on half of the validation
seeds, is better on the other half by a paired interval."""

from pathlib import Path

import pytest
from torch import nn
from torchrl.checkpoint import Checkpoint, CheckpointRotation

from merge_rl.config import ConfigError
from merge_rl.training.checkpoints import VALIDATION_RETURNS, choose_checkpoint, resolve_checkpoint


def write_run(folder, per_step):
    """Checkpoints of a tiny module at the steps of ``per_step`` ({step: per-seed returns or None})."""
    ckpt = Checkpoint(model=nn.Linear(1, 1))
    rotation = CheckpointRotation(folder, keep_last=10, keep_best=("episode_reward", "max"))
    for step, returns in per_step.items():
        meta = {"counters": {"frames": step}, "episode_reward": sum(returns) / len(returns) if returns else 0.0}
        if returns:
            meta[VALIDATION_RETURNS] = returns
        rotation.save(ckpt, step=step, metadata=meta)
    return folder


def frames(path):
    return Checkpoint.manifest(path)["metadata"]["counters"]["frames"]


def test_noise_keeps_the_latest_even_where_an_earlier_mean_is_higher(tmp_path):
    # step 100 has the higher mean (the `best`), but seed for seed it is not reliably better
    run = write_run(tmp_path, {100: [-30.0, -20.0, -41.0, -25.0], 200: [-28.0, -26.0, -40.0, -29.0]})
    assert frames(resolve_checkpoint(run, "best")) == 100
    path, why = choose_checkpoint(run)
    assert frames(path) == 200 and "not better by a paired" in why and "2 validation seeds other than the 2" in why


def test_an_earlier_checkpoint_better_on_every_seed_by_a_clear_margin_is_chosen(tmp_path, capsys):
    run = write_run(
        tmp_path, {100: [-20.0, -21.0, -19.5, -20.5], 200: [-40.0, -41.0, -39.0, -40.5], 300: [-35, -36, -34, -35.5]}
    )
    path = resolve_checkpoint(run)  # the default: chosen, with one line saying which and why
    assert frames(path) == 100
    line = capsys.readouterr().out.strip()
    assert line.startswith("checkpoint: ") and "better than the latest (step 300) by a paired" in line
    assert len(line.splitlines()) == 1


def test_up_to_chooses_among_the_checkpoints_written_by_then(tmp_path):
    # a run whose middle checkpoint is bad: stopped at 250 steps it would have handed out 100
    run = write_run(
        tmp_path,
        {100: [-20.0, -21.0, -19.5, -20.5], 200: [-40.0, -41.0, -39.0, -40.5], 300: [-20.0, -21.0, -19.5, -20.4]},
    )
    assert frames(choose_checkpoint(run)[0]) == 300
    path, why = choose_checkpoint(run, up_to=250)
    assert frames(path) == 100 and "better than the latest (step 200)" in why
    assert frames(choose_checkpoint(run, up_to=200)[0]) == 100
    assert frames(choose_checkpoint(run, up_to=50)[0]) == 100  # none that early: the first


def test_without_per_seed_scores_the_latest(tmp_path):
    run = write_run(tmp_path, {100: None, 200: None})
    path, why = choose_checkpoint(run)
    assert frames(path) == 200 and "no per-seed validation scores" in why
    assert frames(resolve_checkpoint(run, "latest")) == 200


def test_an_unknown_choice_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="which must be one of"):
        resolve_checkpoint(write_run(tmp_path, {100: None}), "luckiest")


def test_the_choice_is_a_load_policy_argument():
    import inspect

    import merge_rl

    assert inspect.signature(merge_rl.load_policy).parameters["which"].default == "chosen"


def test_export_policy_keeps_the_loss_and_config_only_and_loads_the_same_policy(tmp_path):
    import torch

    from merge_rl.training.policy import export_policy, load_policy

    src = Path(__file__).resolve().parents[2] / "pretrained" / "cooperative"
    dst = export_policy(src, tmp_path / "slim")
    a, b = load_policy(src).state_dict(), load_policy(dst).state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert {p.name.split("-", 1)[1] for p in (dst / "components").iterdir()} == {"config", "loss"}
    with pytest.raises(ConfigError, match="exists"):
        export_policy(src, dst)


def test_the_challenger_is_confirmed_on_seeds_it_was_not_picked_on(tmp_path):
    # step 100 is far better on the two seeds it is picked on and no better on the other two: kept out
    run = write_run(tmp_path, {100: [-10.0, -11.0, -40.0, -41.0], 200: [-30.0, -31.0, -40.5, -40.0]})
    path, why = choose_checkpoint(run)
    assert frames(path) == 200 and "not better by a paired" in why
    # one seed can neither pick nor confirm
    one = write_run(tmp_path / "one", {100: [-10.0], 200: [-30.0]})
    assert frames(choose_checkpoint(one)[0]) == 200
