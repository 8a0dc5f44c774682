"""The git revision a record names: "+dirty" for uncommitted code, not for a run's own outputs."""

import subprocess

from vgmr import provenance


def _git(repo, *args):
    subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)


def test_rewritten_outputs_keep_the_revision_clean_and_code_changes_do_not(tmp_path, monkeypatch):
    repo = tmp_path / "clone"
    (repo / "src").mkdir(parents=True)
    (repo / "results").mkdir()
    (repo / "src" / "code.py").write_text("x = 1\n")
    (repo / "results" / "training.json").write_text("{}\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(provenance, "REPO_ROOT", repo)
    assert not provenance.git_revision().endswith("+dirty")
    (repo / "results" / "training.json").write_text('{"stages": {}}\n')  # a run rewrote its record
    assert not provenance.git_revision().endswith("+dirty")
    (repo / "src" / "code.py").write_text("x = 2\n")
    assert provenance.git_revision().endswith("+dirty")
