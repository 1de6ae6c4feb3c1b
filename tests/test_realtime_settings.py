"""The loop's normal-priority settings: timer slack and a session of its own.

Each case runs in a child process: both settings change the calling process (its timer
slack, its session), which the test process must keep as it is. Nothing here reads the
clock for a result: what is asserted is what the kernel reports back.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _in_child(code: str) -> dict[str, object]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def _autogroup_enabled() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def test_timer_slack_is_set_and_read_back_by_the_kernel() -> None:
    out = _in_child(
        """
        import json
        from pathlib import Path
        from app.loop.rt_settings import set_timer_slack
        before = int(Path("/proc/self/timerslack_ns").read_text())
        off = set_timer_slack(0)
        unchanged = int(Path("/proc/self/timerslack_ns").read_text())
        on = set_timer_slack(1)
        after = int(Path("/proc/self/timerslack_ns").read_text())
        print(json.dumps(dict(before=before, off=off, unchanged=unchanged, on=on, after=after)))
        """
    )
    assert out["unchanged"] == out["before"]
    assert out["off"] == f"off (the default, {out['before']} ns)"
    assert out["after"] == 1
    assert out["on"] == f"applied: 1 ns (was {out['before']} ns)"


@pytest.mark.parametrize("own", [True, False])
def test_without_fifo_the_loop_takes_a_session_of_its_own_when_asked(own: bool) -> None:
    out = _in_child(
        f"""
        import json, os
        from pathlib import Path
        from app.config.lab import RealtimeConfig
        from app.loop.rt_settings import apply_realtime
        def group():
            try:
                return Path("/proc/self/autogroup").read_text().split()[0]
            except (OSError, IndexError):  # no such file, or empty (autogroup off, some VMs)
                return None
        sid0, group0 = os.getsid(0), group()
        st = apply_realtime(RealtimeConfig(sched_fifo=False, own_autogroup={own}))
        print(json.dumps(dict(
            report=st.report, pid=os.getpid(), sid0=sid0, sid=os.getsid(0),
            group0=group0, group=group(), slack=int(Path("/proc/self/timerslack_ns").read_text()),
        )))
        """
    )
    report = out["report"]
    assert isinstance(report, dict)
    assert report["policy"] == "SCHED_OTHER"
    assert out["slack"] == 1 and report["timerslack_ns"].startswith("applied: 1 ns")
    if not own:
        assert report["autogroup"] == "off"
        assert out["sid"] == out["sid0"] and out["group"] == out["group0"]
        return
    assert out["sid"] == out["pid"] != out["sid0"]  # the leader of a session of its own
    if _autogroup_enabled() and out["group0"] is not None:
        assert out["group"] != out["group0"]
        assert report["autogroup"] == f"applied: a session of its own ({str(out['group'])[1:]})"
    else:
        assert report["autogroup"].startswith("applied: a session of its own")


def test_under_fifo_the_session_stays() -> None:
    from app.loop.rt_settings import fifo_permission

    if not fifo_permission()[0]:
        pytest.skip("SCHED_FIFO is not allowed for this user")
    out = _in_child(
        """
        import json, os
        from app.config.lab import RealtimeConfig
        from app.loop.rt_settings import apply_realtime
        sid0 = os.getsid(0)
        st = apply_realtime(RealtimeConfig(sched_fifo=True))
        print(json.dumps(dict(report=st.report, sid0=sid0, sid=os.getsid(0))))
        """
    )
    report = out["report"]
    assert isinstance(report, dict)
    if report["policy"] != "SCHED_FIFO":
        pytest.skip(f"the kernel refused SCHED_FIFO: {report['sched_fifo']}")
    assert report["autogroup"] == "not needed (SCHED_FIFO)" and out["sid"] == out["sid0"]


def test_steal_time_is_read_from_the_kernels_cpu_line(tmp_path: Path) -> None:
    from app.loop.rt_settings import steal_ms

    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice (clock ticks)
    stat.write_text(
        "cpu  1297850 6600 76109 366394 2034 0 2246 4189 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n"
    )
    assert steal_ms(stat) == pytest.approx(4189 * 1000.0 / os.sysconf("SC_CLK_TCK"))
    stat.write_text("cpu  1 2 3 4\n")  # a kernel too old to count steal time
    assert np.isnan(steal_ms(stat))
    stat.write_text("intr 5 6 7 8 9 10 11 12 13\n")  # not the cpu line
    assert np.isnan(steal_ms(stat))
    assert np.isnan(steal_ms(tmp_path / "missing"))
    if Path("/proc/stat").exists():  # this machine's own: a count that never goes back
        first = steal_ms()
        assert first >= 0 and steal_ms() >= first
