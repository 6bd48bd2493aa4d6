"""How good an episode's frames are: stale, late and faulted counts, and the verdict on save.

The sampler (:mod:`server.recording.sampler`) counts, per episode:

- ``stale``: frames taken while an arm's newest state was older than the coordinator's
  ``stale_ms`` (the frame holds an old position, not what the arm did);
- ``late``: grid slots the sampler reached late and filled from the newest data;
- ``faulted``: frames taken while an arm reported a latched fault (``ArmState.fault``: a hardware
  error, a lost bus). The coordinator's gate-off reasons are not faults here: a stale state is
  counted as stale, and STOP is the operator's.

An episode whose stale fraction is above ``max_stale_fraction`` (``igbt record
--max-stale-fraction``, default 0.05), or with any faulted frame, is saved with
``success = false`` whatever the operator said, and the save message says why. The counts, the
threshold and the reasons go into the episode's ``igbt/metadata`` under ``"quality"`` (a JSON
text column LeRobot ignores), so a training script can filter on them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

DEFAULT_MAX_STALE_FRACTION = 0.05


@dataclass(frozen=True)
class EpisodeQuality:
    frames: int
    stale: int = 0
    late: int = 0
    faulted: int = 0
    fault: str = ""
    """The first fault seen in the episode (arm: text), empty without one."""
    max_stale_fraction: float = DEFAULT_MAX_STALE_FRACTION

    @property
    def stale_fraction(self) -> float:
        return self.stale / self.frames if self.frames else 0.0

    @property
    def too_stale(self) -> bool:
        return self.stale > 0 and self.stale_fraction > self.max_stale_fraction

    @property
    def flagged(self) -> bool:
        """True: the episode is saved as not success."""
        return self.too_stale or self.faulted > 0

    def reasons(self) -> list[str]:
        """Why the episode is flagged (empty when it is not)."""
        out = []
        if self.too_stale:
            out.append(
                f"{self.stale} of {self.frames} frames stale ({self.stale_fraction:.0%}, "
                f"above {self.max_stale_fraction:.0%})"
            )
        if self.faulted:
            out.append(f"{self.faulted} frames during a fault" + (f" ({self.fault})" if self.fault else ""))
        return out

    def counts(self) -> str:
        """The counts in one phrase: ``711 stale (79%), 6 late, 0 faulted``."""
        return f"{self.stale} stale ({self.stale_fraction:.0%}), {self.late} late, {self.faulted} faulted"

    def summary(self) -> str:
        """For the save message: the reasons when flagged, else the counts that are not zero."""
        if self.flagged:
            return "; ".join(self.reasons()) + (f"; {self.late} late frames filled" if self.late else "")
        parts = []
        if self.stale:
            parts.append(f"{self.stale} stale frames ({self.stale_fraction:.0%}, within {self.max_stale_fraction:.0%})")
        if self.late:
            parts.append(f"{self.late} late frames filled")
        return ", ".join(parts)

    def metadata(self) -> dict[str, Any]:
        """What the episode's metadata stores under ``"quality"`` (JSON)."""
        return {
            "frames": self.frames,
            "stale_frames": self.stale,
            "late_frames": self.late,
            "fault_frames": self.faulted,
            "fault": self.fault,
            "stale_fraction": round(self.stale_fraction, 4),
            "max_stale_fraction": self.max_stale_fraction,
            "flagged": self.flagged,
            "reasons": self.reasons(),
        }
