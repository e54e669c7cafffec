"""sims.runner (the experiment folder, chunks, program and loop) and jaxmpc.compilation, on cheap programs."""

import io
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxmpc import catalog, compilation, parallel
from sims import runner


def _double(x, shared, scale=2.0):
    """A batch function: the runs' ``x`` scaled, plus a shared offset."""
    return {"y": x * scale + shared}


def test_folder_records_checks_and_resumes(tmp_path):
    folder = runner.Folder(tmp_path, "toy", {"duration": 1.0, "added": "default"}, ["run_id", "y"],
                           optional={"added": "default"})
    record = json.loads((tmp_path / runner.CONFIG_FILE).read_text())
    assert record == {"duration": 1.0, "kind": "toy", "format": runner.FORMAT}, "a default-valued optional is left out"
    folder.append(pd.DataFrame({"run_id": ["a", "b"], "y": [1.0, 2.0]}))
    with open(folder.results_path, "a") as f:
        f.write("c,3.")
    again = runner.Folder(tmp_path, "toy", {"duration": 1.0}, ["run_id", "y"])
    assert again.done() == {"a", "b"}, "a last line cut short is dropped"
    assert open(folder.results_path).read().endswith("2.0\n")
    with pytest.raises(ValueError, match="other shared settings \\(duration differ\\)"):
        runner.Folder(tmp_path, "toy", {"duration": 2.0}, ["run_id", "y"])
    with pytest.raises(ValueError, match="has columns"):
        runner.Folder(tmp_path, "toy", {"duration": 1.0}, ["run_id", "z"])
    with pytest.raises(ValueError, match="holds a toy with other shared settings \\(added differ\\)"):
        runner.Folder(tmp_path, "toy", {"duration": 1.0, "added": "other"}, ["run_id", "y"], optional={"added": "x"})


def test_folders_of_the_first_layout_resume_and_newer_ones_are_refused(tmp_path):
    (tmp_path / runner.CONFIG_FILE).write_text(json.dumps({"duration": 1.0}))
    runner.Folder(tmp_path, "toy", {"duration": 1.0}, ["run_id"])
    (tmp_path / runner.CONFIG_FILE).write_text(json.dumps({"duration": 1.0, "format": runner.FORMAT + 1}))
    with pytest.raises(ValueError, match="newer jaxmpc"):
        runner.Folder(tmp_path, "toy", {"duration": 1.0}, ["run_id"])


def test_the_chunk_size_is_kept_by_the_folder(tmp_path, capsys):
    mesh = parallel.runs_mesh()
    folder = runner.Folder(tmp_path, "toy", {}, ["run_id"])
    assert folder.chunk_size(4, mesh) == 4
    again = runner.Folder(tmp_path, "toy", {}, ["run_id"])
    assert again.chunk_size(16, mesh) == 4
    assert "keeps its chunk of 4 runs (asked 16)" in capsys.readouterr().err
    record = json.loads((tmp_path / runner.CONFIG_FILE).read_text())
    record["devices"] = 3
    (tmp_path / runner.CONFIG_FILE).write_text(json.dumps(record))
    with pytest.raises(ValueError, match="computed over 3 device"):
        runner.Folder(tmp_path, "toy", {}, ["run_id"]).chunk_size(4, mesh)


def test_chunks_pad_with_the_last_run():
    todo = pd.DataFrame({"run_id": list("abcde"), "x": range(5)})
    got = list(runner.chunks(todo, 2))
    assert [p.run_id.tolist() for p, _ in got] == [["a", "b"], ["c", "d"], ["e"]]
    assert [q.run_id.tolist() for _, q in got] == [["a", "b"], ["c", "d"], ["e", "e"]]
    with pytest.raises(ValueError, match="at least one run"):
        list(runner.chunks(todo, 0))


def test_load_results_of_missing_empty_and_cut_files(tmp_path):
    assert runner.load_results(tmp_path / "none.csv").empty
    path = tmp_path / "r.csv"
    path.write_text("run_id,y\n0012,1.5\n0013,2")
    rows = runner.load_results(path)
    assert rows.run_id.tolist() == ["0012"] and rows.y.tolist() == [1.5]


def test_run_chunks_computes_appends_and_compiles_once(tmp_path):
    program = runner.Program(fn=_double, batched=(True, False), static=(("scale", 3.0),), what="a toy")
    folder = runner.Folder(tmp_path, "toy", {}, ["run_id", "x", "y"])
    todo = pd.DataFrame({"run_id": [f"r{i}" for i in range(5)], "x": np.arange(5.0)})

    def make_args(padded):
        return jnp.asarray(padded.x.to_numpy()), jnp.asarray(1.0)

    def finish(part, out):
        return part.assign(y=np.asarray(out["y"])[: len(part)])

    stats = runner.run_chunks(todo, 2, program, make_args, finish, folder, max_chunks=2, progress=False)
    assert (stats["computed"], stats["remaining"], stats["chunks"]) == (4, 1, 2)
    stats = runner.run_chunks(todo.iloc[4:], 2, program, make_args, finish, folder, progress=False)
    assert stats["compile_seconds"] == 0.0, "the program of the first call is reused"
    rows = folder.load()
    assert rows.run_id.tolist() == [f"r{i}" for i in range(5)]
    np.testing.assert_array_equal(rows.y, 3.0 * np.arange(5.0) + 1.0)


def test_programs_that_differ_only_in_their_label_are_one():
    a = runner.Program(fn=_double, batched=(True, False), what="one")
    b = runner.Program(fn=_double, batched=(True, False), what="two")
    assert a == b and hash(a) == hash(b)
    assert a != runner.Program(fn=_double, batched=(True, True))


def test_compiled_caches_per_signature_and_notice_prints_after_a_second():
    fn = jax.jit(lambda x, n: jnp.sin(x) * n, static_argnames="n")
    exe, _ = compilation.compiled(fn, jnp.zeros(3), n=2, what="sin")
    again, seconds = compilation.compiled(fn, jnp.ones(3), n=2, what="sin")
    assert again is exe and seconds == 0.0
    other, _ = compilation.compiled(fn, jnp.ones(4), n=2, what="sin")
    assert other is not exe
    np.testing.assert_allclose(exe(jnp.ones(3)), 2 * np.sin(1.0) * np.ones(3), rtol=1e-6)
    stream = io.StringIO()
    with compilation.notice("quick", stream=stream):
        pass
    assert stream.getvalue() == ""
    with compilation.notice("slow", after=0.05, stream=stream):
        time.sleep(0.2)
    assert stream.getvalue().startswith("compiling slow ...") and stream.getvalue().endswith(" s\n")


def test_persistent_cache_folder_and_switch(monkeypatch, tmp_path):
    monkeypatch.setenv(compilation.CACHE_DIR_ENV, str(tmp_path / "c"))
    assert compilation.default_cache_dir() == str(tmp_path / "c")
    monkeypatch.delenv(compilation.CACHE_DIR_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compilation.default_cache_dir() == str(tmp_path / "jaxmpc" / "jax")
    monkeypatch.setenv(compilation.CACHE_SWITCH_ENV, "off")
    assert compilation.enable_persistent_cache() is None


def test_check_dispatch_names_the_running_dispatch():
    running = compilation.cpu_dispatch()
    assert running in catalog.DISPATCH
    compilation.check_dispatch(running)
    other = next(d for d in catalog.DISPATCH if d != running)
    with pytest.raises(ValueError, match=f"--dispatch {other} must be chosen before JAX starts .*dispatches {running}"):
        compilation.check_dispatch(other)
