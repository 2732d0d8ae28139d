"""The design store (enuvo_gen/io/store.py) is trusted as the symbolic cache is: a stored gate row or region
decides what an export claims, so an entry someone else could have written is never read."""
import os
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from enuvo_gen.io.store import cached_json


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A fresh user cache for this test; returns the store's folder."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg" / "enuvo-gen" / "design"


def _counting(value):
    calls = []

    def build():
        calls.append(1)
        return value
    return build, calls


def test_a_stored_result_is_served_without_building_again(store):
    build, calls = _counting({"rows": [1, 2]})
    assert cached_json("gate", b"k", build) == {"rows": [1, 2]}
    assert cached_json("gate", b"k", build) == {"rows": [1, 2]} and len(calls) == 1
    assert oct(store.stat().st_mode & 0o777) == "0o700"
    assert cached_json("gate", b"other key", build) and len(calls) == 2


def test_two_runs_that_miss_at_once_compute_once(store):
    """The second waits for the first's lock (flock: two threads' opens are as separate as two processes') and
    reads its entry; without the lock both would compute (the sleep makes them overlap)."""
    calls = []

    def build():
        calls.append(1)
        time.sleep(0.3)
        return {"rows": [len(calls)]}

    with ThreadPoolExecutor(max_workers=2) as pool:
        values = list(pool.map(lambda _: cached_json("gate", b"k", build), range(2)))
    assert values == [{"rows": [1]}] * 2 and len(calls) == 1


def test_a_stopped_holder_does_not_hang_the_run(store, monkeypatch):
    """After FILL_WAIT_S a waiting run computes the entry itself (an entry is written whole either way)."""
    import enuvo_gen.io.atomic as atomic
    from enuvo_gen.io.atomic import flock_fd
    from enuvo_gen.io.store import _entry

    monkeypatch.setattr(atomic, "FILL_WAIT_S", 0.2)
    entry = _entry("gate", b"k")
    held = flock_fd(entry.with_name(entry.name + ".lock"))   # a holder that never finishes
    try:
        build, calls = _counting("computed")
        assert cached_json("gate", b"k", build) == "computed" and len(calls) == 1
    finally:
        os.close(held)


@pytest.mark.parametrize("tamper", ["writable by others", "symbolic link"])
def test_an_entry_others_could_have_written_is_not_read(store, tmp_path, tamper):
    from enuvo_gen.io.store import keep

    build, calls = _counting("computed")
    cached_json("gate", b"k", build)
    (entry,) = store.glob("gate_*.json")
    keep("gate", b"k", "forged")   # a well-formed entry: only where it lives says not to trust it
    assert cached_json("gate", b"k", build) == "forged"
    if tamper == "writable by others":
        entry.chmod(0o666)
    else:
        forged = tmp_path / "forged.json"
        entry.rename(forged)
        entry.symlink_to(forged)
    assert cached_json("gate", b"k", build) == "computed" and len(calls) == 2


def test_a_store_folder_others_can_write_is_not_used(store, capsys):
    build, calls = _counting("computed")
    store.mkdir(parents=True)
    store.chmod(0o777)
    (store / "gate_forged.json").write_text('{"value": "forged"}')
    assert cached_json("gate", b"k", build) == cached_json("gate", b"k", build) == "computed"
    assert len(calls) == 2 and sorted(os.listdir(store)) == ["gate_forged.json"]   # nothing stored
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "design store" in err and "running without it" in err


def test_the_verdict_summary_key_names_everything_the_runs_read(runtime_model):
    """Another gain, nominal plant, rate or current limit is another entry; the same inputs are the same key."""
    import dataclasses

    from enuvo_gen.design.verdict import _summary_key
    from enuvo_gen.sim.controllers import controller

    spec = controller(runtime_model, "lq_est")
    base = _summary_key(runtime_model, spec, 1000.0, 1.0)
    assert _summary_key(runtime_model, controller(runtime_model, "lq_est"), 1000.0, 1.0) == base
    others = [_summary_key(runtime_model, dataclasses.replace(spec, gains=(spec.gains[0] * 1.001,) + spec.gains[1:]),
                           1000.0, 1.0),
              _summary_key(runtime_model, dataclasses.replace(spec, nominal=(spec.nominal[0] * 1.001,) + spec.nominal[1:]),
                           1000.0, 1.0),
              _summary_key(runtime_model, spec, 500.0, 1.0), _summary_key(runtime_model, spec, 1000.0, None)]
    assert len({base, *others}) == 5


@pytest.mark.slow
def test_a_stored_verdict_summary_is_the_computed_one(runtime_model, store):
    from enuvo_gen.design.verdict import _summary, summary
    from enuvo_gen.sim.controllers import controller

    spec = controller(runtime_model, "lq_est")
    computed = _summary(runtime_model, spec, 1000.0, 1.0)
    assert summary(runtime_model, spec, 1000.0, 1.0) == computed        # the miss, stored
    assert list(store.glob("summary_*.json")) and summary(runtime_model, spec, 1000.0, 1.0) == computed   # the hit


def test_the_weight_search_and_the_region_are_keyed_by_the_code_that_computes_them(runtime_model, monkeypatch):
    """A changed search, simulator, observer or verdict is a new entry (an upgrade never serves a stale design):
    the keys of the weights and of the region hold those modules' sources and the generated model's manifest."""
    from pathlib import Path

    import enuvo_gen.design.lqg as lqg
    from enuvo_gen.design import observer, verdict
    from enuvo_gen.hardware import Hardware
    from enuvo_gen.sim import hardware_loop
    from enuvo_gen.sim.hardware_loop import HardwareLoop

    keys = {}

    def capture(kind, key, build):
        keys[kind] = key
        raise LookupError("captured")

    monkeypatch.setattr(lqg, "cached_json", capture)
    loop, hw = HardwareLoop(runtime_model), Hardware()
    p = list(loop.model_nominal())
    with pytest.raises(LookupError):
        lqg.search_weights(loop, p, hw)
    law = lqg.lqg_law(runtime_model, p, hw, lqg.LQWeights(1.0, 0.0, 1.0, 1.0))
    with pytest.raises(LookupError):
        lqg.cached_region(loop, law, hw, p)
    manifest = (Path(runtime_model.directory) / "manifest.json").read_bytes()
    for kind in ("weights", "roa"):
        for module in (lqg, observer, verdict, hardware_loop):
            assert Path(module.__file__).read_bytes() in keys[kind], (kind, module.__name__)
        assert manifest in keys[kind]


def test_a_write_that_fails_keeps_nothing_and_leaves_no_temporary(store, monkeypatch):
    """A full disk while an entry is written: the result is still returned, nothing is stored and the cut
    temporary is removed (it stayed in the store, one per process id)."""
    import pathlib

    from enuvo_gen.io import store as design_store

    real = pathlib.Path.write_text

    def full_disk(self, data, *args, **kwargs):
        real(self, data[:5], *args, **kwargs)           # a cut file, then the error
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_text", full_disk)
    design_store.keep("gate", b"k", {"rows": [1]})
    assert sorted(p.name for p in store.iterdir()) == []


def _wrong_shapes(entry_text: str) -> dict:
    """Entries that are not what keep() wrote for (gate, b"k"): valid JSON of another shape (the store's format
    before its checksum; a list; a number where an object is), cut short, edited by hand, or copied from another
    key. Built from ``entry_text``, the real entry's text."""
    import json

    doc = json.loads(entry_text)
    edited = dict(doc, value_json=str(doc.get("value_json")).replace("1", "7"))
    return {"older format": '{"value": {"rows": 1}}', "a list": "[1, 2]", "a number": "3", "null": "null",
            "cut short": entry_text[:len(entry_text) // 2], "empty": "",
            "edited value": json.dumps(edited), "value not text": json.dumps(dict(doc, value_json=[1])),
            "another kind": json.dumps(dict(doc, kind="roa")), "another key": json.dumps(dict(doc, key_sha256="0" * 64)),
            "another format": json.dumps(dict(doc, format="x"))}


def test_an_entry_of_another_shape_is_a_miss(store):
    """Each wrong entry is a miss: computed again (never a TypeError in the caller) and stored over, so the next
    run hits the computed value."""
    build, calls = _counting({"rows": [1, 2]})
    cached_json("gate", b"k", build)
    (entry,) = store.glob("gate_*.json")
    good = entry.read_text()
    for name, text in _wrong_shapes(good).items():
        entry.write_text(text)
        before = len(calls)
        assert cached_json("gate", b"k", build) == {"rows": [1, 2]} and len(calls) == before + 1, name
        assert entry.read_text() == good, name                                   # stored over
        assert cached_json("gate", b"k", build) == {"rows": [1, 2]} and len(calls) == before + 1, name
