"""`vgmr bench` prints what each benchmark measured, and on what."""

import types

from vgmr import bench, provenance
from vgmr.provenance import host


def test_the_benchmarks_name_the_host_and_what_it_stole_from_each_suite(monkeypatch, capsys):
    suite = types.SimpleNamespace(run=lambda: [("step", 0.5, "s")])
    monkeypatch.setattr(bench.importlib, "import_module", lambda name: suite)
    ticks = iter([(10, 1000), (30, 1200)])
    monkeypatch.setattr(provenance, "cpu_ticks", lambda: next(ticks))
    bench.run_suites(["env"])
    assert capsys.readouterr().out.splitlines() == [f"[bench] on {host()}", "[env] step: 0.5 s",
                                                    "[env] CPU time stolen by the host meanwhile: 10 %"]
