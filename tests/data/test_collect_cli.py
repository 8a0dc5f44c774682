import pytest

from vgmr.cli import main
from vgmr.data import load_manifest, read_dataset


def test_collect_demos_at_smoke_scale_resumes(tmp_path, capsys):
    args = ["collect", "--scale", "smoke", "--results", str(tmp_path),
            "--set", "data__n_train_tasks=2", "--set", "data__shard_size=1",
            "--set", "env__image_size=32", "--set", "vlm__patch_size=16"]
    assert main([*args, "--max-shards", "1"]) == 0
    assert "run the same command again to resume" in capsys.readouterr().out
    assert main(args) == 0
    out = tmp_path / "smoke" / "data" / "demos"
    manifest = load_manifest(out)
    assert len(manifest["params"]["seeds"]) == 2 and manifest["params"]["image_size"] == 32
    assert read_dataset(out / "demos", "demos").num_rows == manifest["rows"]["demos"] > 0
    assert f"{out}: 2 tasks x 2 configurations" in capsys.readouterr().out


def test_collect_errors_name_the_problem(tmp_path):
    with pytest.raises(SystemExit, match=r"stage rollouts cannot start: .*smoke/checkpoints/pretrain/done.json nor"):
        main(["collect", "--scale", "smoke", "--what", "rollouts", "--results", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"data.p_learner=2.0; allowed: 0 <= p_learner <= 1"):
        main(["collect", "--scale", "smoke", "--results", str(tmp_path), "--set", "data__p_learner=2"])
    with pytest.raises(SystemExit, match=r"data.n_train_tasks=5000; allowed: at most 2000"):
        main(["collect", "--scale", "smoke", "--results", str(tmp_path), "--set", "data__n_train_tasks=5000"])
