"""Nothing executes from outside: the symbolic cache and the compiled simulator libraries are used only from
folders and entries private to the user (enuvo_gen.io.trusted, enuvo_gen.io.cache, enuvo_gen.io.compile)."""
import fcntl
import os
import pickle
import stat
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import pytest

from enuvo_gen.io import trusted
from enuvo_gen.io.cache import SymbolicCache
from enuvo_gen.io import compile as sim_compile

KEY = "k" * 64


class _Payload:
    """Unpickling this runs a command (what a planted pickle would do)."""

    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


def _chown_to_nobody(path):
    if os.geteuid() != 0:
        pytest.skip("giving a file to another owner needs root")
    os.chown(path, 65534, 65534)


@pytest.fixture
def umask0():
    old = os.umask(0)
    yield
    os.umask(old)


def _plant(cache_dir, flag):
    """A valid-looking entry whose payload runs ``touch flag`` when unpickled."""
    writer = SymbolicCache(cache_dir, key=KEY)
    writer._trust = None   # plant it as an attacker would, whatever the folder's mode
    writer.store("model", "placeholder")
    path = writer.path("model")
    import hashlib

    from enuvo_gen.io.cache import CACHE_MAGIC
    payload = pickle.dumps({"key": KEY, "value": _Payload(flag)})
    path.write_bytes(CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    return path


@pytest.mark.parametrize("how", ["0777", "1777", "other owner"])
def test_cache_others_can_write_is_not_unpickled(tmp_path, how):
    folder = tmp_path / "cache"
    folder.mkdir()
    flag = tmp_path / "ran"
    _plant(folder, flag)
    if how == "other owner":
        _chown_to_nobody(folder)
    else:
        os.chmod(folder, int(how, 8))
    cache = SymbolicCache(folder, key=KEY)
    assert cache.untrusted is not None
    assert cache.lookup("model") == (False, None)
    assert not flag.exists()
    assert "cache folder not used" in cache.events[0][1]
    cache.put("model", 1)   # nothing is stored into such a folder either
    assert "not stored" in cache.events[-1][1]


def _open_to_others(path, how):
    """Make the entry ``path`` one others could have written: mode 0666, another owner, or a symbolic link."""
    if how == "0666":
        os.chmod(path, 0o666)
    elif how == "other owner":
        _chown_to_nobody(path)
    else:
        real = path.with_name(f"elsewhere-{path.name}")
        path.rename(real)
        path.symlink_to(real)


@pytest.mark.parametrize("how", ["0666", "other owner", "symlink"])
def test_cache_entry_others_can_write_is_not_unpickled(tmp_path, how):
    folder = tmp_path / "cache"
    flag = tmp_path / "ran"
    path = _plant(folder, flag)
    os.chmod(folder, 0o700)
    _open_to_others(path, how)
    cache = SymbolicCache(folder, key=KEY)
    assert cache.untrusted is None
    assert cache.lookup("model") == (False, None) and not flag.exists()
    assert "entry not used" in cache.events[0][1]


def _plant_import_scans(folder):
    """A valid import-scan memo claiming no module imports anything: trusted, it would leave most of the
    builder modules out of the key (a stale entry would then be served after an edit)."""
    import hashlib
    import json

    from enuvo_gen.io.cache import CACHE_MAGIC, IMPORT_SCANS

    real = SymbolicCache(folder)
    real.store("entry", 1)   # using the cache saves its import scans
    memo = folder / IMPORT_SCANS
    data = json.loads(memo.read_bytes().split(b"\n", 2)[2])
    payload = json.dumps({"scanner": data["scanner"], "scans": {k: [] for k in data["scans"]}}).encode()
    memo.write_bytes(CACHE_MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    return real.key, memo


@pytest.mark.parametrize("how", ["folder 0777", "0666", "other owner", "symlink"])
def test_import_scans_others_can_write_are_not_read(tmp_path, how):
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    true_key, memo = _plant_import_scans(folder)
    if how == "folder 0777":
        os.chmod(folder, 0o777)
    else:
        _open_to_others(memo, how)
    assert SymbolicCache(folder).key == true_key


def test_private_import_scans_are_read(tmp_path):
    """The check above is not vacuous: the same planted memo, private, IS read (and gives another key)."""
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    true_key, _ = _plant_import_scans(folder)
    assert SymbolicCache(folder).key != true_key


def test_private_entry_is_used(tmp_path):
    """The check above is not vacuous: the same planted entry in a private folder IS unpickled."""
    folder = tmp_path / "cache"
    flag = tmp_path / "ran"
    _plant(folder, flag)
    SymbolicCache(folder, key=KEY).lookup("model")
    assert flag.exists()


def test_cache_created_private_whatever_the_umask(tmp_path, umask0):
    folder = tmp_path / "a" / "cache"
    cache = SymbolicCache(folder, key=KEY)
    cache.put("model", {"x": 1})
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o700
    assert stat.S_IMODE(cache.path("model").stat().st_mode) == 0o600
    assert SymbolicCache(folder, key=KEY).lookup("model") == (True, {"x": 1})


def test_entry_holding_none_is_a_miss(tmp_path):
    cache = SymbolicCache(tmp_path / "c", key=KEY)
    cache.store("model", None)
    assert cache.load("model") == (False, "holds no value")


@pytest.mark.slow
def test_cli_warns_once_and_runs_without_the_cache(tmp_path):
    folder = tmp_path / "cache"
    folder.mkdir()
    os.chmod(folder, 0o777)
    proc = subprocess.run([sys.executable, "-m", "enuvo_gen", "derive", "--cache-dir", str(folder)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("\n") == 1 and "warning: cache" in proc.stderr and "others" in proc.stderr
    assert list(folder.iterdir()) == []


def test_read_bounded_refuses_fifo_device_and_growth(tmp_path):
    fifo = tmp_path / "p.toml"
    os.mkfifo(fifo)
    with pytest.raises(trusted.UnreadableInput, match="FIFO"):
        trusted.read_bounded(fifo, 100)   # returns at once: never blocks on a FIFO nobody writes
    with pytest.raises(trusted.UnreadableInput, match="device"):
        trusted.read_bounded("/dev/zero", 100)
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    with pytest.raises(trusted.UnreadableInput, match="more than 100 bytes"):
        trusted.read_bounded(big, 100)
    assert trusted.read_bounded(big, 101) == b"x" * 101


# --- compiled simulator libraries ---------------------------------------------------------------------------

def _function(tag=1.0):
    x = ca.SX.sym("x")
    return ca.Function(f"trust_f{int(tag)}", [x], [x * tag + 1.0])


@pytest.fixture
def fresh_loads(monkeypatch):
    sim_compile._loaded.cache_clear()
    sim_compile._warn_not_private.cache_clear()
    yield
    sim_compile._loaded.cache_clear()


def _lib(cache, f):
    return next(p for p in cache.iterdir() if p.name.startswith(f.name()) and p.suffix == ".so")


@pytest.mark.needs_cc
def test_libraries_private_whatever_the_umask(tmp_path, umask0, fresh_loads):
    cache = tmp_path / "home" / "sim"
    f = _function(2.0)
    assert float(sim_compile.compiled(f, cache)(3.0)) == 7.0
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700
    lib = _lib(cache, f)
    assert stat.S_IMODE(lib.stat().st_mode) & 0o077 == 0
    assert sim_compile.library_problem(lib) is None
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        [lib.name, lib.name + sim_compile.RECORD_SUFFIX, lib.name + sim_compile.LOCK_SUFFIX])
    assert stat.S_IMODE((cache / (lib.name + sim_compile.LOCK_SUFFIX)).stat().st_mode) == 0o600


@pytest.mark.needs_cc
def test_a_library_asked_for_at_once_is_built_once(tmp_path, fresh_loads):
    """Threads (and the suite's worker processes: the lock is a file's flock) that ask for the same library at
    once compile it once; the others wait and load the one built."""
    cache = tmp_path / "sim"
    log = tmp_path / "compiles"
    wrapper = tmp_path / "cc-wrapper"
    wrapper.write_text(f'#!/bin/sh\necho x >> {log}\nsleep 0.3\nexec cc "$@"\n')
    wrapper.chmod(0o755)
    f = _function(7.0)
    with ThreadPoolExecutor(4) as pool:
        libs = list(pool.map(lambda _: sim_compile.compiled_library(f, cache, compiler=str(wrapper)), range(4)))
    assert len(set(libs)) == 1 and sim_compile.library_problem(libs[0]) is None
    assert log.read_text().count("x") == 1


def _compile_in_child(cache):
    """Build/load trust_f3 in a fresh process (a library mapped here must not be truncated under us)."""
    code = ("import casadi as ca; from enuvo_gen.io.compile import compiled; x = ca.SX.sym('x'); "
            f"f = ca.Function('trust_f3', [x], [x * 3.0 + 1.0]); print(float(compiled(f, {str(cache)!r})(1.0)))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "4.0", proc.stderr
    return next(p for p in cache.iterdir() if p.name.startswith("trust_f3") and p.suffix == ".so")


@pytest.mark.needs_cc
@pytest.mark.parametrize("damage", ["truncated", "replaced"])
def test_damaged_or_replaced_library_is_rebuilt_not_loaded(tmp_path, damage):
    cache = tmp_path / "sim"
    lib = _compile_in_child(cache)
    flag = tmp_path / "constructor_ran"
    if damage == "truncated":
        lib.write_bytes(lib.read_bytes()[:4096])   # loaded, this is a SIGBUS
    else:
        src = tmp_path / "evil.c"
        src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void evil(void) '
                       f'{{ FILE *f = fopen("{flag}", "w"); if (f) fclose(f); }}\n'
                       'double trust_f3(void) { return 0; }\n')
        subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    assert sim_compile.library_problem(lib) is not None
    _compile_in_child(cache)
    assert not flag.exists() and sim_compile.library_problem(lib) is None


@pytest.mark.needs_cc
def test_library_in_a_folder_others_can_write_is_not_loaded(tmp_path, fresh_loads, capsys):
    cache = tmp_path / "sim"
    f = _function(4.0)
    sim_compile.compiled(f, cache)
    lib = _lib(cache, f)
    os.chmod(cache, 0o777)
    sim_compile._loaded.cache_clear()
    before = lib.stat().st_mtime_ns
    assert float(sim_compile.compiled(f, cache)(1.0)) == 5.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "can be written by others" in err
    assert lib.stat().st_mtime_ns == before   # neither loaded nor rewritten: built in a private scratch folder


@pytest.mark.needs_cc
def test_dead_build_folders_removed_live_ones_kept(tmp_path, fresh_loads):
    cache = tmp_path / "sim"
    cache.mkdir(mode=0o700)
    dead = cache / f"{sim_compile.BUILD_PREFIX}dead"
    live = cache / f"{sim_compile.BUILD_PREFIX}live"
    for build in (dead, live):
        build.mkdir()
        (build / "lock").write_text("")
        (build / "cc123.s").write_text("compiler temporary")
    legacy, young = cache / "tmpab12cd", cache / f"{sim_compile.BUILD_PREFIX}young"
    for build in (legacy, young):
        build.mkdir()
        (build / "cc456.s").write_text("compiler temporary")
    os.utime(legacy, (1e9, 1e9))   # an earlier version's build folder, long dead
    fd = os.open(live / "lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        sim_compile.compiled(_function(5.0), cache)
        assert not dead.exists() and (live / "cc123.s").exists()
        assert not legacy.exists() and young.exists()   # unlocked but young: maybe just created, left alone
    finally:
        os.close(fd)


@pytest.mark.needs_cc
def test_compiler_temporaries_stay_in_the_build_folder(tmp_path, fresh_loads):
    cache = tmp_path / "sim"
    seen = tmp_path / "tmpdir_seen"
    wrapper = tmp_path / "cc-wrapper"
    wrapper.write_text(f'#!/bin/sh\necho "$TMPDIR" > {seen}\ntouch "$TMPDIR/ccXXXX.s"\nexec cc "$@"\n')
    wrapper.chmod(0o755)
    sim_compile.compiled(_function(6.0), cache, compiler=str(wrapper))
    assert seen.read_text().strip().startswith(str(cache / sim_compile.BUILD_PREFIX))
    assert not list(cache.rglob("*.s"))


def test_template_bytecode_is_loaded_only_from_private_entries(tmp_path):
    """Jinja's bytecode cache (issue 19) holds marshalled code: it is read only from a private folder and a
    private file of the user, and not used at all with a cache folder others can write."""
    from enuvo_gen.codegen.generate import _compiled_templates
    from enuvo_gen.codegen.jinja_env import environment

    env = environment(None)
    name = "model.h.jinja"
    source = env.loader.get_source(env, name)[0]
    before = env.bytecode_cache
    with _compiled_templates(SymbolicCache(tmp_path / "cache"), None):
        bc = env.bytecode_cache
        bucket = bc.get_bucket(env, name, None, source)
        bucket.code = compile("x = 1", "<probe>", "exec")
        bc.set_bucket(bucket)
        path = bc._get_cache_filename(bucket)
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        assert stat.S_IMODE(os.stat(bc.directory).st_mode) == 0o700
        assert bc.get_bucket(env, name, None, source).code is not None       # ours: served
        os.chmod(path, 0o666)
        assert bc.get_bucket(env, name, None, source).code is None           # others could have written it
        os.chmod(path, 0o600)
        os.chmod(bc.directory, 0o777)
        assert bc.get_bucket(env, name, None, source).code is None           # its folder is open to others
    assert env.bytecode_cache is before
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    with _compiled_templates(SymbolicCache(shared), None):
        assert env.bytecode_cache is before                                  # an open cache: no bytecode at all
