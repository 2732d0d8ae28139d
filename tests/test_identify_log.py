"""The identification log format (enuvo_gen/identify/log.py): round trip, every refusal as one line naming the file,
the line and the column, bounded memory, and an atomic writer that never overwrites a log it did not write."""
import math
import tracemalloc

import numpy as np
import pytest

from enuvo_gen.errors import EnuvoError, OutputError
from enuvo_gen.identify.errors import LogError
from enuvo_gen.identify.log import (EXPERIMENT_ORDER, JITTER, check_excitation, iter_chunks, read_log,
                                    write_log)

#: The header line of the hand-written logs below is line 4 (format, rate, counts_per_rev), rows from line 5.
HEAD = "# enuvo-gen log 1\n# rate_Hz = 100\n# counts_per_rev = 400\n"
HEADER = "t_s,encoder_counts,u_cmd_A,status,experiment\n"
FIRST_ROW_LINE = 5


def _rows(n=50, period=0.01):
    """Rows written by hand (not by the module's writer): a ramp of counts and a square current."""
    return [f"{k * period:.6f},{3 * k},{0.1 if (k // 5) % 2 else -0.1},0,wheel_steps\n" for k in range(n)]


def _write(tmp_path, text, name="run.csv"):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return path


def _one_line_error(path, *, line, column=None):
    with pytest.raises(LogError) as info:
        read_log(path)
    message = str(info.value)
    assert "\n" not in message
    prefix = f"{path}:{line}: " + (f"column {column}: " if column else "")
    assert message.startswith(prefix), message
    return message


def test_a_hand_written_log_reads_into_arrays_with_phi_from_the_counts(tmp_path):
    path = _write(tmp_path, HEAD + HEADER + "".join(_rows()))
    log = read_log(path)
    assert len(log) == 50 and log.rate_hz == 100 and log.counts_per_rev == 400
    assert log.t[3] == pytest.approx(0.03)
    # 3 counts per row at 400 counts per turn of phi
    assert log.phi[10] == pytest.approx(30 * 2 * math.pi / 400)
    assert log.phi_quantum == pytest.approx(2 * math.pi / 400)
    assert log.columns["u_cmd_A"][5] == pytest.approx(0.1) and log.columns["u_cmd_A"][0] == pytest.approx(-0.1)
    assert log.columns["encoder_counts"].dtype == np.int64
    assert EXPERIMENT_ORDER[log.columns["experiment"][0]] == "wheel_steps"
    assert log.lines[0] == FIRST_ROW_LINE and log.lines[-1] == FIRST_ROW_LINE + 49


def test_the_writer_round_trips_every_column_and_the_experiment_per_row(tmp_path):
    rng = np.random.default_rng(3)
    n = 300
    columns = {"t_s": 12.5 + np.arange(n) / 1000.0, "tilt_rad": rng.normal(size=n), "gyro_radps": rng.normal(size=n),
               "encoder_counts": rng.integers(-5000, 5000, n), "u_cmd_A": rng.normal(size=n),
               "u_meas_A": rng.normal(size=n), "v_supply_V": 7.4 + rng.normal(size=n) * 0.01,
               "speed_cmd_mps": np.zeros(n), "status": rng.integers(0, 7, n)}
    experiments = ["wheel_steps"] * 100 + ["wheel_chirp"] * 200
    path = write_log(tmp_path / "sim.csv", columns, rate_hz=1000.0, experiment=experiments, counts_per_rev=1000)
    log = read_log(path)
    for name, values in columns.items():
        assert np.allclose(log.columns[name], values, rtol=1e-11, atol=1e-12), name
    assert log.rows_of("wheel_chirp").sum() == 200 and not log.rows_of("wheel_chirp")[:100].any()
    chirp = log.select(log.rows_of("wheel_chirp"))
    assert len(chirp) == 200 and chirp.lines[0] == log.lines[100]


def test_a_log_is_ours_to_overwrite_only_when_our_writer_wrote_it(tmp_path):
    columns = {"t_s": np.arange(5) / 100.0, "phi_rad": np.zeros(5), "u_cmd_A": np.zeros(5)}
    path = write_log(tmp_path / "sim.csv", columns, rate_hz=100.0, experiment="idle")
    write_log(path, columns, rate_hz=100.0, experiment="balance")   # ours: replaced
    assert "balance" in path.read_text()
    recorded = _write(tmp_path, HEAD + HEADER + "".join(_rows()), "robot.csv")   # a robot's log: no writer mark
    before = recorded.read_bytes()
    with pytest.raises(OutputError, match="not written by enuvo-gen"):
        write_log(recorded, columns, rate_hz=100.0, experiment="idle")
    assert recorded.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.csv", "sim.csv"]   # no temporary left


def _replace_line(text, line, new):
    lines = text.splitlines(keepends=True)
    lines[line - 1] = new
    return "".join(lines)


GOOD = HEAD + HEADER + "".join(_rows())


@pytest.mark.parametrize("text, line, column, words", [
    (GOOD.replace("t_s,encoder_counts,u_cmd_A,status,", "t_s,encoder_counts,u_cmd_A,"), 4, "status", "missing"),
    (GOOD.replace("u_cmd_A,status", "u_cmd_A,statuss"), 4, "statuss", "unknown column"),
    (GOOD.replace("u_cmd_A,", "current_A,"), 4, "current_A", "unknown column"),
    (GOOD.replace("u_cmd_A,", "u_cmd_mA,"), 4, "u_cmd_mA", "unit 'mA' differs"),
    (GOOD.replace("t_s,", "t_ms,"), 4, "t_ms", "unit 'ms' differs"),
    (GOOD.replace("u_cmd_A,", "encoder_counts,"), 4, "encoder_counts", "twice"),
    (_replace_line(GOOD, 20, "0.140000,45,0.1,0,wheel_steps\n"), 20, "t_s", "not after"),
    (_replace_line(GOOD, 20, "0.155000,45,nan,0,wheel_steps\n"), 20, "u_cmd_A", "not finite"),
    (_replace_line(GOOD, 21, "0.160000,48,-inf,0,wheel_steps\n"), 21, "u_cmd_A", "not finite"),
    (_replace_line(GOOD, 21, "0.160000,48,0.1A,0,wheel_steps\n"), 21, "u_cmd_A", "not a number"),
    (_replace_line(GOOD, 21, "0.160000,48.5,0.1,0,wheel_steps\n"), 21, "encoder_counts", "not a whole number"),
    (_replace_line(GOOD, 21, "0.160000,48,0.1,0,wheel_stepz\n"), 21, "experiment", "not a routine"),
    (_replace_line(GOOD, 21, "0.160000,48,0.1,0\n"), 21, None, "4 fields, the header has 5"),
    (_replace_line(GOOD, 21, "\n"), 21, None, "empty line"),
    # one lost sample: a step of two periods
    (_replace_line(GOOD, 21, ""), 21, "t_s", "lost sample"),
    (GOOD.replace("# rate_Hz = 100\n", "# rate_Hz = 150\n"), FIRST_ROW_LINE + 1, "t_s", "declared period"),
    (GOOD.replace("# rate_Hz = 100\n", ""), 2, None, "no rate_Hz"),
    (GOOD.replace("# rate_Hz = 100\n", "# rate_Hz = fast\n"), 2, None, "must be a number > 0"),
    (GOOD.replace("# counts_per_rev = 400\n", ""), 3, "encoder_counts", "counts_per_rev"),
    (GOOD.replace("# counts_per_rev = 400\n", "# counts_per_rev = 400.5\n"), 3, None, "whole number"),
    (GOOD.replace("# counts_per_rev = 400\n", "# gain = 3\n"), 3, None, "key one of"),
    (GOOD.replace("# enuvo-gen log 1", "# enuvo-gen log 2"), 1, None, "not an enuvo-gen log"),
    (HEAD + HEADER, 0, None, "no rows"),
    (HEAD + HEADER + "".join(_rows(1)), FIRST_ROW_LINE, "t_s", "1 rows span 0 s"),
])
def test_a_bad_log_is_one_line_naming_the_file_line_and_column(tmp_path, text, line, column, words):
    message = _one_line_error(_write(tmp_path, text), line=line, column=column)
    assert words in message, message


def test_a_drifting_rate_within_the_jitter_is_refused_by_the_mean_period(tmp_path):
    """98 Hz declared as 100: every step is within the 25 % jitter, the mean period is 2 % off."""
    rows = [f"{k / 98.0:.6f},{k},0.1,0,idle\n" for k in range(200)]
    message = _one_line_error(_write(tmp_path, HEAD + HEADER + "".join(rows)), line=FIRST_ROW_LINE + 199,
                              column="t_s")
    assert "mean period" in message


@pytest.mark.parametrize("step, accepted", [(1 + JITTER * 0.9, True), (1 + JITTER * 1.1, False),
                                            (1 - JITTER * 0.9, True), (1 - JITTER * 1.1, False)])
def test_the_stated_jitter_tolerance_is_the_limit_of_one_step(tmp_path, step, accepted):
    times = list(np.arange(100) * 0.01)
    times[50:] = [t + (step - 1) * 0.01 for t in times[50:]]
    rows = [f"{t:.9f},{k},0.1,0,idle\n" for k, t in enumerate(times)]
    path = _write(tmp_path, HEAD + HEADER + "".join(rows))
    if accepted:
        assert len(read_log(path)) == 100
    else:
        _one_line_error(path, line=FIRST_ROW_LINE + 50, column="t_s")


def test_not_utf8_a_folder_and_a_missing_file_are_one_line_each(tmp_path):
    bad = _write(tmp_path, (HEAD + HEADER).encode() + b"0.0,1,0.1,0,idle\xff\n")
    assert "not UTF-8" in _one_line_error(bad, line=FIRST_ROW_LINE)
    assert "does not exist" in _one_line_error(tmp_path / "nope.csv", line=0)
    assert "not a regular file" in _one_line_error(tmp_path, line=0)


def test_a_log_error_is_a_value_error_of_the_cli_with_exit_code_2(tmp_path):
    assert issubclass(LogError, ValueError) and issubclass(LogError, EnuvoError) and LogError.exit_code == 2


def test_a_missing_channel_and_a_quiet_log_name_the_column(tmp_path):
    log = read_log(_write(tmp_path, GOOD))
    with pytest.raises(LogError, match=r":4: column gyro_radps or tilt_rad: missing"):
        log.channel("gyro_radps", "tilt_rad")
    with pytest.raises(LogError, match=r"column u_cmd_A: varies by 0.2 A only; .* needs at least 0.5 A .*too quiet"):
        check_excitation(log, "u_cmd_A", log.columns["u_cmd_A"], 0.5, "A", "the wheel estimate")
    check_excitation(log, "u_cmd_A", log.columns["u_cmd_A"], 0.1, "A", "the wheel estimate")


def test_a_fault_deep_in_a_large_log_names_its_line_across_chunks(tmp_path):
    rows = _rows(5000)
    rows[4321] = rows[4321].replace(",0,wheel_steps", ",x,wheel_steps")
    message = _one_line_error(_write(tmp_path, HEAD + HEADER + "".join(rows)), line=FIRST_ROW_LINE + 4321,
                              column="status")
    assert "'x' is not a whole number" in message
    rows = _rows(5000)
    rows[4096] = rows[4095]   # a repeated time exactly at a chunk boundary (CHUNK_ROWS would be too large here)
    path = _write(tmp_path, HEAD + HEADER + "".join(rows), "b.csv")
    with pytest.raises(LogError, match=f":{FIRST_ROW_LINE + 4096}: column t_s: time"):
        for _ in iter_chunks(path, chunk_rows=1024):
            pass


def _peaks(path, chunk_rows):
    tracemalloc.start()
    try:
        rows = sum(len(chunk.lines) for _, chunk in iter_chunks(path, chunk_rows=chunk_rows))
        _, chunked_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        log = read_log(path, chunk_rows=chunk_rows)
        _, whole_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert rows == len(log)
    return chunked_peak, whole_peak, sum(a.nbytes for a in log.columns.values()) + log.lines.nbytes


@pytest.mark.slow
def test_reading_a_large_log_takes_memory_of_its_numbers_and_one_chunk(tmp_path):
    """Iterating in chunks of 1024 rows peaks at the same memory for 10 000 and 60 000 rows (bounded by the chunk,
    not the file); the whole read below the arrays it returns plus a few chunks (not a list of the rows' strings)."""
    sizes, peaks = [], []
    for n in (10_000, 60_000):
        lines = "".join(f"{k * 0.01:.2f},{k},{0.25 * ((k // 7) % 3)},0,wheel_chirp\n" for k in range(n))
        path = _write(tmp_path, HEAD + HEADER + lines, f"{n}.csv")
        chunked_peak, whole_peak, numbers = _peaks(path, 1024)
        assert whole_peak < 2.5 * numbers + 2e6, (whole_peak, numbers)
        sizes.append(path.stat().st_size)
        peaks.append(chunked_peak)
    assert peaks[1] < 1.2 * peaks[0] and peaks[1] < sizes[1] / 2, (peaks, sizes)
