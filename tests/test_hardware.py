"""Xeryon driver, emulator, replay and MCAP logs, against the emulated controller (fast)."""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from metarobo import cli
from metarobo.errors import ConfigError
from metarobo.hardware.emulator import EmulatedController, LoopbackEmulator, PtyEmulator
from metarobo.hardware.limits import XLA_5_55_1250, LimitError
from metarobo.hardware.mcaplog import (
    ACTION,
    COMMANDED,
    MEASURED,
    RunLog,
    cadence_times,
    load_actuation,
    read_log,
    summarize,
)
from metarobo.hardware.protocol import (
    FAULTS,
    Status,
    acce_to_accel,
    accel_to_acce,
    encode,
    mm_to_counts,
    parse_line,
    read_settings,
)
from metarobo.hardware.replay import Schedule, Segment, load_schedule, run_replay
from metarobo.hardware.xeryon import ConnectionLostError, StageFaultError, XeryonStage

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "experiments" / "schedule_example.yaml"
MOTION_TAGS = ("DPOS", "SCAN", "INDX", "SSPD", "ACCE", "DECE")


def short_schedule(duration_s: float = 0.3, waveform: str = "triangle") -> Schedule:
    return Schedule(20.0, (Segment(14.0, 2.0, duration_s, waveform), Segment(16.0, 1.5, duration_s, waveform)))


def received(emulator) -> list[str]:
    time.sleep(0.02)  # let the emulator take in the last lines (1 ms latency)
    return [line for _, line in emulator.controller.received]


def run_cli(monkeypatch, *argv: str) -> int:
    return cli.main(list(argv))


# -- limits ---------------------------------------------------------------------------------------
def test_limits_name_the_limit_and_the_excess():
    with pytest.raises(LimitError, match=r"peak speed 2\*pi\*f\*A = 502\.7 mm/s exceeds the stage's 400 mm/s by 25\.7 %"):
        XLA_5_55_1250.check_segment(20.0, 4.0, "sine", moving_mass_g=5.0)
    with pytest.raises(LimitError, match=r"peak acceleration .* = 119\.4 m/s\^2 exceeds the stage's 100 m/s\^2 \(min\(840 m/s\^2, 5 N / 50 g\)"):
        XLA_5_55_1250.check_segment(55.0, 1.0, "sine", moving_mass_g=50.0)  # speed 346 mm/s is fine
    assert issubclass(LimitError, ConfigError)
    # the numbers: a sine reaches about 64 Hz at 1 mm and 12.7 Hz at 5 mm (2 pi f A <= 400 mm/s)
    XLA_5_55_1250.check_segment(63.6, 1.0, "sine", moving_mass_g=5.0)
    XLA_5_55_1250.check_segment(12.7, 5.0, "sine", moving_mass_g=5.0)
    with pytest.raises(LimitError, match="peak speed"):
        XLA_5_55_1250.check_segment(64.0, 1.0, "sine", moving_mass_g=5.0)
    with pytest.raises(LimitError, match="half travel"):
        XLA_5_55_1250.check_segment(1.0, 30.0, "triangle", moving_mass_g=5.0)
    assert XLA_5_55_1250.accel_limit_mm_s2(20.0) == pytest.approx(250e3)
    assert XLA_5_55_1250.accel_limit_mm_s2(2.0) == pytest.approx(840e3)
    demand = XLA_5_55_1250.check_segment(14.0, 2.0, "triangle", moving_mass_g=20.0)
    assert demand.peak_speed_mm_s == pytest.approx(112.0)


def test_example_schedule_is_feasible_and_an_infeasible_one_names_its_segment():
    schedule, _ = load_schedule(EXAMPLE)
    assert [s.frequency_hz for s in schedule.segments] == [14.0, 16.0]
    assert schedule.duration_s == pytest.approx(2.0)
    schedule.validate()
    bad = Schedule(20.0, (Segment(14.0, 2.0, 1.0), Segment(80.0, 2.0, 1.0)))
    with pytest.raises(LimitError, match=r"segment 2 \(80 Hz, 2 mm, triangle\): peak speed 4\*A\*f = 640\.0 mm/s"):
        bad.validate()


def test_reference_waveforms_and_continuous_phase():
    schedule = short_schedule(0.25)
    assert schedule.position_mm(0.0) == pytest.approx(0.0)
    assert schedule.position_mm(1 / 56) == pytest.approx(2.0)  # quarter period of 14 Hz
    assert schedule.position_mm(3 / 56) == pytest.approx(-2.0)
    t = np.linspace(0, schedule.duration_s, 5001)
    x = np.array([schedule.position_mm(v) for v in t])
    assert np.max(np.abs(np.diff(x))) < 0.05  # no jump at the segment boundary (0.25 s = 3.5 cycles)
    turns = schedule.turn_times_s()
    assert np.allclose(np.abs([schedule.position_mm(v) for v in turns[:7]]), 2.0)
    sine = Schedule.constant(10.0, 1.0, 1.0, 20.0, "sine")
    assert sine.position_mm(0.025) == pytest.approx(1.0)
    assert sine.streamed_only


# -- protocol -------------------------------------------------------------------------------------
def test_protocol_lines_units_status_and_settings(tmp_path):
    assert encode("DPOS", 800) == b"DPOS=800\n"
    assert parse_line(b"X:EPOS=-1600\r\n") == ("EPOS", "-1600")
    assert mm_to_counts(1.0, 800) == 800
    assert acce_to_accel(accel_to_acce(250e3)) <= 250e3
    assert Status.THERMAL_PROTECTION_1 in FAULTS and Status.POSITION_FAIL in FAULTS
    assert Status.ENCODER_VALID not in FAULTS
    settings = tmp_path / "settings_default.txt"
    settings.write_text("% Xeryon settings\nX:SSPD=100 % mm/s\nLLIM=-20\nPOLI=5\n")
    assert read_settings(settings, 800) == [("SSPD", "100000"), ("LLIM", "-16000"), ("POLI", "5")]


# -- driver ---------------------------------------------------------------------------------------
def test_driver_indexes_on_start_refuses_out_of_range_before_sending_and_stops_on_exit():
    with LoopbackEmulator(EmulatedController(start_mm=1.0)) as emulator:
        with XeryonStage(emulator.serial, moving_mass_g=20.0) as stage:
            assert stage.status & Status.ENCODER_VALID
            assert stage.latest.counts == 0  # at the index
            before = list(emulator.controller.received)
            with pytest.raises(LimitError, match="half travel"):
                stage.move_to(30.0)
            with pytest.raises(LimitError, match="speed = 500.0 mm/s exceeds the stage's 400 mm/s"):
                stage.set_speed(500.0)
            with pytest.raises(LimitError, match="acceleration"):
                stage.set_acceleration(300e3)  # above 5 N / 20 g
            with pytest.raises(LimitError):
                stage.send("SCAN", 2)
            time.sleep(0.01)
            assert [l for _, l in emulator.controller.received[len(before) :] if not l.endswith("?")] == []
            stage.set_speed(100.0)
            stage.move_to(-3.0)
            deadline = time.monotonic() + 1.0
            while not (stage.latest.counts == -2400 and stage.status & Status.POSITION_REACHED):
                assert time.monotonic() < deadline
                time.sleep(0.005)
        lines = received(emulator)
    assert lines.index("INDX=0") < lines.index("DPOS=-2400")
    assert lines[-2:] == ["STOP=0", "INFO=0"]


def test_driver_over_a_pseudo_terminal():
    with PtyEmulator() as emulator:
        with XeryonStage(emulator.port, moving_mass_g=20.0) as stage:
            assert stage.query("SOFT") == "metarobo-emulator"
            stage.set_speed(50.0)
            stage.move_to(0.5)
            time.sleep(0.1)
            assert stage.latest.position_mm == pytest.approx(0.5)
        assert received(emulator)[-2:] == ["STOP=0", "INFO=0"]


def test_stage_fault_stops_the_run():
    with LoopbackEmulator() as emulator:
        with pytest.raises(StageFaultError, match="THERMAL_PROTECTION_1"):
            with XeryonStage(emulator.serial, moving_mass_g=20.0) as stage:
                emulator.controller.model.faults |= Status.THERMAL_PROTECTION_1
                time.sleep(0.05)
                stage.check_health()
        assert "STOP=0" in received(emulator)


def test_index_not_found_still_stops():
    with LoopbackEmulator(EmulatedController(start_mm=5.0, index_speed_mm_s=1.0)) as emulator:
        with pytest.raises(Exception, match="index not found"):
            with XeryonStage(emulator.serial, moving_mass_g=20.0, index_timeout_s=0.1):
                pass
        assert "STOP=0" in received(emulator)


# -- replay ---------------------------------------------------------------------------------------
def assert_within_limits(lines: list[str], mass_g: float) -> None:
    checker = XeryonStage(None, moving_mass_g=mass_g)
    for line in lines:
        tag, value = parse_line(line)
        if value != "?":
            checker.validate(tag, value)


def test_replay_commands_stay_within_limits_and_track(tmp_path):
    schedule = short_schedule(0.4)
    with LoopbackEmulator(EmulatedController(moving_mass_g=20.0)) as emulator:
        summary = run_replay(schedule, emulator.serial, tmp_path / "run.mcap")
        lines = received(emulator)
    assert_within_limits(lines, 20.0)
    dpos = sorted({int(l.split("=")[1]) for l in lines if l.startswith("DPOS=")})
    assert dpos == [-1600, -1200, 1200, 1600]  # targets mode: +/-A only
    assert "SSPD=112000" in lines and "SSPD=96000" in lines  # 4 A f
    assert lines[-2:] == ["STOP=0", "INFO=0"]
    assert summary["complete"]
    assert summary["measured_range_mm"][1] > 1.5
    # tracking is measured in real time against an emulator thread: 0.05-0.16 mm after the lag on an
    # idle machine, but a loaded CI machine can stall the thread for tens of ms (1.07 mm seen once).
    # A real tracking fault fails every attempt; a stall seldom hits two more runs in a row.
    errors = [summary["rms_error_after_lag_mm"]]
    for attempt in range(2):
        if min(errors) < 1.0:
            break
        with LoopbackEmulator(EmulatedController(moving_mass_g=20.0)) as emulator:
            errors.append(run_replay(schedule, emulator.serial, tmp_path / f"retry{attempt}.mcap")["rms_error_after_lag_mm"])
    assert min(errors) < 1.0, f"tracking error after the lag {errors} mm in every attempt"


def test_streamed_sine_replay(tmp_path):
    schedule = Schedule.constant(8.0, 1.0, 0.4, 20.0, "sine")
    with LoopbackEmulator(EmulatedController(moving_mass_g=20.0)) as emulator:
        summary = run_replay(schedule, emulator.serial, tmp_path / "sine.mcap", rate_hz=250.0)
        lines = received(emulator)
    assert_within_limits(lines, 20.0)
    assert sum(l.startswith("DPOS=") for l in lines) > 50
    assert summary["measured_range_mm"][1] > 0.8 and summary["measured_range_mm"][0] < -0.8
    t_s, x_mm = load_actuation(tmp_path / "sine.mcap")
    assert t_s[0] < 0.02 and t_s[-1] == pytest.approx(0.4, abs=0.05)
    assert x_mm.shape == t_s.shape


def test_cadence_times_undo_receive_jitter_and_keep_times_they_cannot_explain():
    rng = np.random.default_rng(0)
    true = 0.1 + 0.005 * 1.0002 * np.arange(400)  # a controller clock 200 ppm slow
    received = true + 0.004 + rng.exponential(0.0015, true.size)  # link latency plus host scheduling
    fitted = cadence_times(received, 0.005)
    spread = lambda e: float(np.std(e))
    assert spread(fitted - true) < 1e-4 < spread(received - true) / 10
    lost = np.delete(received, np.arange(150, 160))  # ten samples lost: the index no longer tells the time
    assert np.array_equal(cadence_times(lost, 0.005), lost)


def test_emulated_stream_keeps_the_controller_cadence_when_the_host_is_late():
    ctrl = EmulatedController()
    ctrl.handle("POLI=5", 0.0), ctrl.handle("INFO=1", 0.0)
    ctrl.advance(0.0)
    burst = ctrl.advance(0.0231)  # the serving thread was descheduled for 23 ms
    assert burst.count(b"EPOS=") == 4  # samples due at 5, 10, 15 and 20 ms, none skipped
    assert ctrl.advance(0.0249) == b"" and ctrl.advance(0.0251).count(b"EPOS=") == 1


def test_dropped_connection_stops_the_run_with_a_clear_error_and_a_readable_log(tmp_path):
    log = tmp_path / "drop.mcap"
    with LoopbackEmulator(EmulatedController(moving_mass_g=20.0), drop_after_s=0.3) as emulator:
        with pytest.raises(ConnectionLostError, match="connection to .* lost") as info:
            run_replay(short_schedule(1.0), emulator.serial, log)
    assert any("could not send STOP" in note for note in getattr(info.value, "__notes__", []))
    contents = read_log(log)
    assert contents.complete
    assert len(contents.messages[MEASURED]) > 20
    end = [m for m in contents.messages[ACTION] if m["action"] == "end"]
    assert "ConnectionLostError" in end[0]["detail"]["reason"]


def test_dropped_pty_connection_through_the_cli(tmp_path, monkeypatch, capsys):
    with PtyEmulator(EmulatedController(moving_mass_g=20.0), drop_after_s=0.5) as emulator:
        code = run_cli(monkeypatch, "replay", str(EXAMPLE), "--port", emulator.port, "--log", str(tmp_path / "r.mcap"))
    assert code == 1
    assert "connection to" in capsys.readouterr().err
    assert read_log(tmp_path / "r.mcap").complete


def test_exception_mid_run_stops_the_stage(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = XeryonStage.move_to

    def failing_move_to(self, position_mm):
        calls["n"] += 1
        if calls["n"] == 5:
            raise RuntimeError("boom")
        original(self, position_mm)

    monkeypatch.setattr(XeryonStage, "move_to", failing_move_to)
    with LoopbackEmulator() as emulator:
        with pytest.raises(RuntimeError, match="boom"):
            run_replay(short_schedule(), emulator.serial, tmp_path / "x.mcap")
        lines = received(emulator)
    assert lines[-2:] == ["STOP=0", "INFO=0"]
    end = [m for m in read_log(tmp_path / "x.mcap").messages[ACTION] if m["action"] == "end"]
    assert "boom" in end[0]["detail"]["reason"]


def test_ctrl_c_stops_the_stage(tmp_path):
    sent: list[float] = []

    def interrupt_once_moving(emulator) -> None:
        # Ctrl-C once the schedule's motion has begun (its first target or scan command), not after
        # a fixed delay: on a busy machine a timer could fire only after the whole schedule had run
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not any(line.startswith(("DPOS", "SCAN")) for _, line in list(emulator.controller.received)):
            time.sleep(0.005)
        sent.append(time.monotonic() - start)
        os.kill(os.getpid(), signal.SIGINT)

    # the subject is the replay's answer to KeyboardInterrupt, whatever SIGINT handler an earlier
    # test or library left installed
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with LoopbackEmulator() as emulator:
            start = time.monotonic()
            threading.Thread(target=interrupt_once_moving, args=(emulator,), daemon=True).start()
            try:
                run_replay(short_schedule(10.0), emulator.serial, tmp_path / "c.mcap")
            except KeyboardInterrupt:
                pass
            else:
                pytest.fail(f"the replay ran to its end: SIGINT sent at {sent} s, {time.monotonic() - start:.2f} s after the start;"
                            f" handler before the test: {previous!r}")
            lines = received(emulator)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert "STOP=0" in lines
    assert not any(l.startswith(MOTION_TAGS) for l in lines[lines.index("STOP=0") :])
    end = [m for m in read_log(tmp_path / "c.mcap").messages[ACTION] if m["action"] == "end"]
    assert end[0]["detail"]["reason"] == "interrupted (Ctrl-C)"


def test_ctrl_c_during_stage_set_up_still_ends_the_log(tmp_path, monkeypatch):
    from metarobo.hardware import replay

    def interrupted(stage):  # Ctrl-C while the stage is being set up, before any motion
        raise KeyboardInterrupt

    monkeypatch.setattr(replay, "_versions", interrupted)
    with LoopbackEmulator() as emulator:
        with pytest.raises(KeyboardInterrupt):
            run_replay(short_schedule(1.0), emulator.serial, tmp_path / "s.mcap")
        lines = received(emulator)
    assert not any(line.startswith(("DPOS", "SCAN")) for line in lines)
    end = [m for m in read_log(tmp_path / "s.mcap").messages[ACTION] if m["action"] == "end"]
    assert [m["detail"]["reason"] for m in end] == ["interrupted (Ctrl-C)"]


# -- CLI ------------------------------------------------------------------------------------------
def test_cli_infeasible_schedule_exits_before_any_byte_reaches_the_port(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("moving_mass_g: 20\nsegments:\n  - {frequency_hz: 30, amplitude_mm: 5, duration_s: 1, waveform: sine}\n")
    with PtyEmulator() as emulator:
        code = run_cli(monkeypatch, "replay", str(bad), "--port", emulator.port, "--log", str(tmp_path / "b.mcap"))
        time.sleep(0.02)
        assert emulator.controller.received == []
    assert code == 2
    assert "peak speed 2*pi*f*A = 942.5 mm/s exceeds the stage's 400 mm/s" in capsys.readouterr().err
    assert not (tmp_path / "b.mcap").exists()


def test_cli_dry_run_log_inspect_and_no_overwrite(tmp_path, monkeypatch, capsys):
    schedule = tmp_path / "s.yaml"
    schedule.write_text(
        "moving_mass_g: 20\ndesign: designs/example.json\nsegments:\n"
        "  - {frequency_hz: 14, amplitude_mm: 2.0, duration_s: 0.3, waveform: triangle}\n"
    )
    log = tmp_path / "run.mcap"
    assert run_cli(monkeypatch, "replay", str(schedule), "--dry-run", "--log", str(log)) == 0
    assert "tracking: RMS" in capsys.readouterr().out
    assert run_cli(monkeypatch, "replay", str(schedule), "--dry-run", "--log", str(log)) == 2
    assert "already exists" in capsys.readouterr().err
    assert run_cli(monkeypatch, "replay", str(schedule), "--dry-run", "--log", str(log), "--force") == 0
    capsys.readouterr()
    assert run_cli(monkeypatch, "log", "inspect", str(log)) == 0
    out = capsys.readouterr().out
    assert "finished" in out and "design: designs/example.json" in out and "controller_soft" in out
    assert run_cli(monkeypatch, "replay", str(schedule), "--log", str(tmp_path / "n.mcap")) == 2  # no --port
    missing = ["--port", str(tmp_path / "no-such-port"), "--log", str(tmp_path / "n.mcap")]
    assert run_cli(monkeypatch, "replay", str(schedule), *missing) == 1
    assert "cannot open" in capsys.readouterr().err and not (tmp_path / "n.mcap").exists()


# -- logs -----------------------------------------------------------------------------------------
def test_log_is_readable_while_open_and_when_truncated(tmp_path):
    path = tmp_path / "live.mcap"
    log = RunLog(path, flush_interval_s=0.05)
    log.metadata("d", {"a": 1}, {"metarobo": "x"})
    for i in range(400):
        log.measured(i * 1e-3, math.sin(i * 1e-2), i)
        log.commanded(i * 1e-3, 0.0, 0.0)
        if i % 50 == 0:
            time.sleep(0.06)  # lets the writer flush a chunk
    copy = tmp_path / "copy.mcap"
    shutil.copy(path, copy)  # the writer is still open: a crash or unplugged cable now
    live = read_log(copy)
    assert not live.complete and "not finished" in live.note
    n = len(live.messages[MEASURED])
    assert 300 <= n <= 400  # everything up to the last flushed chunk
    assert [m["counts"] for m in live.messages[MEASURED]] == list(range(n))
    cut = tmp_path / "cut.mcap"
    data = copy.read_bytes()
    cut.write_bytes(data[: len(data) - 100])  # cut mid-chunk
    partial = read_log(cut)
    assert not partial.complete and 0 < len(partial.messages[MEASURED]) <= n
    assert summarize(cut)["complete"] is False
    log.close()
    done = read_log(path)
    assert done.complete and len(done.messages[MEASURED]) == 400 and len(done.messages[COMMANDED]) == 400


def test_log_refuses_to_overwrite(tmp_path):
    path = tmp_path / "a.mcap"
    path.write_bytes(b"user data")
    with pytest.raises(FileExistsError, match="--force"):
        RunLog(path)
    assert path.read_bytes() == b"user data"


def test_load_schedule_errors_name_the_key(tmp_path, monkeypatch):
    path = tmp_path / "s.yaml"
    path.write_text("segments:\n  - {frequency_hz: 14, amplitude_mm: 2, duration_s: 1}\n")
    with pytest.raises(ConfigError, match="moving_mass_g"):
        load_schedule(path)
    path.write_text("moving_mass_g: 20\nsegments:\n  - {frequency_hz: 14, amplitude: 2, duration_s: 1}\n")
    with pytest.raises(ConfigError, match=re.escape(f"{path}:3: segments[0].amplitude: unknown key (did you mean 'amplitude_mm'?)")):
        load_schedule(path)
    path.write_text("moving_mass_g: 20\nsignal: {t_s: [0, 0.1, 0.2, 0.3], position_mm: [0, 1, 0, -1]}\n")
    schedule, _ = load_schedule(path)
    assert schedule.streamed_only and schedule.duration_s == pytest.approx(0.3)
