"""What the recorder missed of the run: spans of sim time with no clock tick heard.

The sim publishes one tick every control period, reliably; a recorder that accepts a
tick more than ``SLACK`` periods after the previous one did not hear the run in between
(it was frozen or starved, or its link was lost and came back). ``on_tick`` returns that
span, from the last stamp heard before it to the first after it (the other messages of
those two edge ticks may be missing in part: a tick's clock and the rest of it arrive
apart, and the stall can fall between them); ``Gaps`` keeps them, with
the spans the log could not be written (``unwritten``: a full disk), for the recorder to
say and to write into the log (``patrol.missing``). A clock that goes back (a restarted
sim) starts afresh. Pure: stamps in, spans out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SLACK = 1.5  # periods between two ticks that are still no gap


@dataclass
class Span:
    start: float  # [s] sim time: the last stamp heard before it
    end: float | None  # [s] the first after it (None: not heard again)
    why: str
    messages: int | None = None  # how many messages were lost, when known

    def text(self) -> str:
        end = "the end" if self.end is None else f"t={self.end:.2f} s"
        n = "" if self.messages is None else f" ({self.messages} messages)"
        return f"t={self.start:.2f} s to {end}{n}: {self.why}"

    def entry(self) -> dict[str, Any]:
        """The span as a ``patrol.missing`` entry (patrol.log.reader.Missing)."""
        return {"start": self.start, "end": self.end, "messages": self.messages, "why": self.why}


@dataclass
class Gaps:
    period: float  # [s] sim time between two ticks (the scenario's control period)
    last: float | None = None  # [s] the newest tick heard
    spans: list[Span] = field(default_factory=list)

    def on_tick(self, stamp: float) -> Span | None:
        """A tick of the clock was accepted: the span missed before it, if any."""
        last = self.last
        if last is None or stamp < last - self.period:
            self.last = stamp  # the first tick, or a clock that went back
            return None
        self.last = max(last, stamp)
        if stamp - last <= SLACK * self.period:
            return None
        span = Span(last, stamp, "no clock tick heard (the recorder stalled or lost its link)")
        self.spans.append(span)
        return span

    def unwritten(self, start: float, end: float | None, messages: int) -> Span:
        """A span whose messages could not be written (the log's disk was full)."""
        span = Span(start, end, "not written: the log could not be written", messages)
        self.spans.append(span)
        return span

    def missed(self) -> float:
        """[s] of sim time in the spans with an end."""
        return sum(s.end - s.start for s in self.spans if s.end is not None)
