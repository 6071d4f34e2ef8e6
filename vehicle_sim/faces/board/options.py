"""`vehicle-sim --board-option KEY=VALUE` (repeatable): the BoardFace settings a test or a user may change.

- dvl=on|off: send the DVL's messages (default: on for ardusub, off for px4, whose ODOMETRY is the fix);
- legacy=1: an ArduSub older than 4.0 (SET_MESSAGE_INTERVAL answered UNSUPPORTED; REQUEST_DATA_STREAM works);
- max_rate=HZ: cap every stream (a slow link or a busy board);
- drift_ppm=X: the board's clock runs fast by X ppm; boot_s=S: the board's boot clock at sim time 0;
- rc_timeout=S: ArduSub's RC_OVERRIDE_TIME (s, default 3).
"""

from __future__ import annotations

KEYS = {
    "dvl": ("dvl", lambda v: {"on": True, "off": False}[v]),
    "legacy": ("message_interval", lambda v: {"1": False, "0": True}[v]),
    "max_rate": ("max_rate_hz", float),
    "drift_ppm": ("drift_ppm", float),
    "boot_s": ("boot_s", float),
    "rc_timeout": ("rc_override_time_s", float),
}


def parse_board_options(items: list[str] | None) -> dict:
    """KEY=VALUE items -> BoardFace keyword arguments; ValueError (one line) naming a bad item."""
    out: dict = {}
    for item in items or []:
        key, sep, val = str(item).partition("=")
        if not sep or key not in KEYS:
            raise ValueError(f"--board-option {item!r}: expected KEY=VALUE with KEY one of {', '.join(KEYS)}")
        name, conv = KEYS[key]
        try:
            out[name] = conv(val)
        except (KeyError, ValueError):
            raise ValueError(f"--board-option {item!r}: bad value (see vehicle-sim --help)") from None
    return out
