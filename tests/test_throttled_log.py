"""core/stats.ThrottledLog: throttling per key, and severities mixed on one rclpy logger (a
call site whose severity changes is refused by rclpy: that crashed the hardware interface when
a watchdog hold's WARN was followed by its INFO)."""

from __future__ import annotations

from excavator_control.core.stats import ThrottledLog


class _Logger:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def __getattr__(self, level: str):
        return lambda text: self.lines.append((level, text))


def test_one_message_per_period_per_key_and_the_suppressed_count() -> None:
    lg = _Logger()
    log = ThrottledLog(lg, period_s=1.0)
    assert log.log("a", "first", 0.0)
    assert not log.log("a", "again", 0.5)
    assert log.log("b", "other key", 0.6)
    assert log.log("a", "later", 1.2)
    assert lg.lines == [("warning", "first"), ("warning", "other key"),
                        ("warning", "later (+1 similar in the last 1.2 s)")]


def test_levels_mixed_on_a_real_rclpy_logger() -> None:
    from rclpy.logging import get_logger

    log = ThrottledLog(get_logger("throttled_log_test"), period_s=0.0)
    for i, level in enumerate(("warning", "info", "error", "debug", None, "info")):
        assert log.log(f"k{i}", f"message {i}", float(i), level=level)
