"""The progress line: rewritten in place on a terminal, whole lines at a bounded rate anywhere else."""
from __future__ import annotations

import io

from core.progress import Progress


class Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_a_terminal_gets_one_line_rewritten_and_blanked_where_a_shorter_state_ends():
    out = Stream(tty=True)
    line = Progress(out)
    line.show("campaign 1/3: kill sim")
    line.show("campaign 2/3: ok")
    line.done()
    assert out.getvalue() == "\rcampaign 1/3: kill sim\rcampaign 2/3: ok      \n"
    assert out.getvalue().count("\n") == 1


def test_a_file_gets_whole_lines_at_most_every_period_and_the_last_state_at_the_end():
    out, clock = Stream(tty=False), Clock()
    line = Progress(out, every_s=10.0, clock=clock)
    for k in range(121):            # 12 s of a run showing its state every 0.1 s
        clock.t = k * 0.1
        line.show(f"running {clock.t:4.1f} s")
    line.done()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines == ["running  0.0 s", "running 10.0 s", "running 12.0 s"]


def test_a_file_does_not_get_the_last_state_twice():
    out, clock = Stream(tty=False), Clock()
    line = Progress(out, every_s=10.0, clock=clock)
    line.show("trial 1/1")
    line.done()
    assert out.getvalue() == "trial 1/1\n"


def test_disabled_writes_nothing_and_a_stream_without_isatty_is_a_file():
    out = Stream(tty=True)
    line = Progress(out, enabled=False)
    line.show("x")
    line.done()
    assert out.getvalue() == ""
    plain = io.StringIO()
    line = Progress(plain)
    line.show("x")
    line.done()
    assert plain.getvalue() == "x\n"


def test_a_period_of_zero_writes_every_state_once_in_a_file():
    out, clock = Stream(tty=False), Clock()
    line = Progress(out, every_s=0.0, clock=clock)
    for name in ("kill sim", "stop sim", "kill driver"):
        line.show(name)
    line.done()
    assert out.getvalue() == "kill sim\nstop sim\nkill driver\n"


def test_pace_tells_the_speed_and_the_time_left_at_it():
    from core.progress import pace
    assert pace(0.0, 10.0, 0.0) == ""                       # nothing run yet: no speed to tell
    assert pace(5.0, 10.0, 2.0) == "2.5 x real time, 2 s left"
    assert pace(1.0, 241.0, 2.0) == "0.50 x real time, 8 min 00 s left"
    assert pace(10.0, 10.0, 4.0) == "2.5 x real time, 0 s left"
    assert pace(1.0, 1e9, 0.4) == "2.5 x real time, 4630 days left"   # a duration typed with three zeros too many
    assert pace(3600.0, 7200.0 + 3600.0, 3600.0) == "1.0 x real time, 2 h 00 min left"
