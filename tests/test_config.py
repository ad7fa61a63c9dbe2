"""Strict, typed configuration: every bad value is one message naming its field, before anything runs."""

import json

import pytest

from edison.cli import main
from edison.config import Config, ConfigError, apply_overrides, resolve


def err(capsys) -> str:
    return capsys.readouterr().err


@pytest.mark.parametrize("pair, needle", [
    ("lr=abc", "lr must be a number (got 'abc')"),
    ("gamma=abc", "gamma must be a number"),
    ("clip=abc", "clip must be a number"),
    ("lr=Infinity", "lr must be a number (got 'Infinity')"),
    ("vf_coef=NaN", "vf_coef must be a number (got 'NaN')"),
    ("clip=Infinity", "clip must be a number"),
    ("target_kl=-1", "target_kl must be > 0"),
    ("target_kl=abc", "target_kl"),
    ("epochs=2.5", "epochs must be an integer (got 2.5)"),
    ("epochs=true", "epochs must be an integer (got True)"),
    ("lr=true", "lr must be a number (got True)"),
    ("hidden=[32,true]", "hidden.1 must be an integer"),
    ("hidden=[]", "hidden must have at least 1 item"),
    ("gamma=1.5", "gamma must be <= 1"),
    ("num_envs=100000", "num_envs must be <= 4096"),
    ("num_envs=4000", "num_envs (4000) is more than a worker's share of batch_size"),
    ("buffer_ema=0", "buffer_ema must be > 0"),
])
def test_bad_set_values_are_one_line_naming_the_field(tmp_path, capsys, pair, needle):
    out = tmp_path / "run"
    assert main(["train", "--task", "tetris", "--steps", "2000", "--set", pair, "--out", str(out), "--quiet"]) == 2
    msg = err(capsys)
    assert msg.startswith("edison: error:") and needle in msg and msg.count("\n") == 1, msg
    assert not out.exists()


def test_the_same_values_in_a_config_file_are_rejected_by_name():
    good = Config().to_json()
    for key, value, needle in [("lr", "abc", "lr must be a number"), ("gamma", float("nan"), "gamma must be a finite"),
                               ("clip", float("inf"), "clip must be a finite"), ("target_kl", -1.0, "target_kl must be > 0"),
                               ("seed", 2**70, "seed must be <= 2147483647"), ("steps", True, "steps must be an integer"),
                               ("colour", 1, "unknown config key 'colour'")]:
        with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
            Config.from_json({**good, key: value})


def test_seed_overflow_is_a_plain_message(tmp_path, capsys):
    assert main(["train", "--task", "tetris", "--seed", str(2**64), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert "seed must be <= 2147483647" in err(capsys)


def test_defaults_and_overrides_keep_their_types_and_json_is_standard():
    cfg = resolve({"steps": 1000}, {"task": "tetris", "seed": 3}, ["lr=1", "hidden=[8, 8]", "task.width=8"])
    assert cfg.lr == 1.0 and isinstance(cfg.lr, float) and cfg.hidden == [8, 8] and cfg.task_args == {"width": 8}
    text = json.dumps(cfg.to_json(), allow_nan=False)
    assert Config.from_json(json.loads(text)) == cfg
    # keys missing from an older config.json take their defaults
    old = cfg.to_json()
    del old["top_k"]
    assert Config.from_json(old).top_k == Config().top_k
    with pytest.raises(ConfigError, match="cannot --set 'seed'"):
        apply_overrides(cfg, ["seed=4"])
    with pytest.raises(ConfigError, match="settable keys"):
        apply_overrides(cfg, ["nonsense=1"])
    with pytest.raises(ConfigError, match="lr must be > 0"):
        cfg.lr = 0.0  # assignments are validated too


@pytest.mark.parametrize("arg, needle", [
    ("width=100000", "width must be in 3..64"),
    ("height=1000000", "height must be in 4..256"),
    ("width=true", "width must be an integer"),
])
def test_task_sizes_are_bounded(tmp_path, capsys, arg, needle):
    assert main(["train", "--task", "tetris", "--task-arg", arg, "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert needle in err(capsys)


def test_auto_workers_and_threads_follow_the_cores_and_the_batch():
    from edison.config import resolve_auto

    c = resolve({}, {"workers": "auto", "torch_threads": "auto", "batch_size": 2048, "num_envs": 16})
    assert (c.workers, c.torch_threads) == ("auto", "auto")
    r = resolve_auto(c, cores=16)
    assert (r.workers, r.torch_threads) == (16, 16)
    small = resolve_auto(resolve({}, {"workers": "auto", "batch_size": 64, "num_envs": 16}), cores=16)
    assert small.workers == 4  # each worker's share still fills its num_envs slots
    assert resolve_auto(c, cores=1).workers == 1
    fixed = resolve({}, {"workers": 3, "torch_threads": 2})
    assert resolve_auto(fixed, cores=16) is fixed
    assert resolve({}, {}).workers == 1 and resolve({}, {}).torch_threads == 1  # the defaults stay 1
    from edison.tasks.robots.task import RobotTask

    robot = RobotTask("locomotion2d").train_defaults
    assert (robot["workers"], robot["torch_threads"]) == ("auto", "auto")


@pytest.mark.parametrize("pair, needle", [
    ("workers=many", 'workers must be a positive integer or "auto" (got \'many\')'),
    ("workers=0", "workers must be >= 1 (got 0)"),
    ("torch_threads=2.5", 'torch_threads must be a positive integer or "auto" (got 2.5)'),
    ("learner_device=tpu", "learner_device must be one of: cpu, cuda (got 'tpu')"),
])
def test_auto_fields_and_the_device_say_what_they_take(pair, needle):
    with pytest.raises(ConfigError) as e:
        resolve({}, {"task": "tetris"}, [pair])
    assert needle in str(e.value) and str(e.value).count(";") == 0, str(e.value)


def test_cli_workers_auto_is_written_as_a_number_and_resume_takes_only_the_device(tmp_path, capsys):
    out = tmp_path / "run"
    tiny = ["--set", "batch_size=32", "--set", "num_envs=32", "--set", "minibatch=32", "--set", "epochs=1",
            "--set", "eval_episodes=1", "--set", "hidden=[8,8]"]
    assert main(["train", "--task", "tetris", "--steps", "64", "--workers", "auto", "--out", str(out), "--quiet",
                 *tiny]) == 0
    assert json.loads((out / "config.json").read_text())["workers"] == 1  # 32 steps fill one worker's 32 slots
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--set", "lr=0.1", "--quiet"]) == 2
    assert "--set learner_device=... may change" in err(capsys)
    assert main(["train", "--resume", str(out), "--set", "learner_device=cpu", "--quiet"]) == 0
    with pytest.raises(SystemExit):
        main(["train", "--task", "tetris", "--workers", "many", "--out", str(tmp_path / "x")])
