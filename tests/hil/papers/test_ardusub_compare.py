"""The ArduSub comparison's own rows (issue 20's acceptance, in process): pid flies bluerov2-square from
ArduSub's start depth no later than ArduSub's 70.8 s with RMSE <= 0.03 m, l1 (depth and pitch only) gets a
refusal row instead of holding at waypoint 1, and --reuse-ardusub keeps ArduSub's row of an earlier run."""

from __future__ import annotations

from hil.papers import ardusub_compare as ac

OLD = """# ArduSub vs our controllers on the same physics

Mission: bluerov2-square (...), start depth 1.66 m, vehicle bluerov2-heavy, physics vehicle_sim (same for all
rows); ArduSub in a network namespace: True; load 4.5.

| flown by | waypoints reached | RMSE (m) | worst (m) | time to finish (s) | thrust used (N s) |
| --- | ---: | ---: | ---: | ---: | ---: |
| ArduSub 4.7.0-dev (SITL, its own EKF and controllers) | 5/5 | 0.134 | 0.210 | 70.8 | 1121 |
| ours: pid | 5/5 | 0.011 | 0.029 | 121.8 | 1316 |
"""


def test_ours_beat_ardusubs_time_and_refuse_what_they_cannot_fly(tmp_path, capsys):
    md, out = tmp_path / "old.md", tmp_path / "new.md"
    md.write_text(OLD)
    assert ac.main(["--reuse-ardusub", str(md), "--controllers", "pid,l1", "--out", str(out)]) == 0
    text = out.read_text()
    rows = {ln.split(" | ")[0][2:]: ln.split(" | ") for ln in text.splitlines() if ln.startswith("| ")}
    assert rows["ArduSub 4.7.0-dev (SITL, its own EKF and controllers)"][4] == "70.8"  # kept as it was
    pid = rows["ours: pid"]
    assert pid[1] == "5/5" and float(pid[4]) <= 70.8 and float(pid[2]) <= 0.03  # was 121.8 s
    assert "cannot move horizontally" in rows["ours: l1"][1] and "items 2, 3, 4, 5" in rows["ours: l1"][1]
    assert ac.main(["--reuse-ardusub", str(tmp_path / "none.md")]) == 2
    assert "cannot read" in capsys.readouterr().err
