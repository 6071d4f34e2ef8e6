"""The ArduSub comparison's own rows (issue 20's acceptance, in process): pid flies bluerov2-square from
ArduSub's start depth no later than ArduSub's 70.8 s with RMSE <= 0.03 m, and with WP_YAW_MODE 4 (the
thrust heading) with less thrust than ArduSub's 1121 N s too (nose first it cannot: the drag at 0.3 m/s
costs ~113 N s per metre, more than ArduSub spent at its 0.18 m/s); the breakdown table says where the thrust
goes; l1 (depth and pitch only) gets a refusal row instead of holding at waypoint 1; --reuse-ardusub keeps
ArduSub's row of an earlier run."""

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
    argv = ["--reuse-ardusub", str(md), "--controllers", "pid,l1", "--yaw-modes", "4", "--out", str(out)]
    assert ac.main(argv) == 0
    text = out.read_text()
    main, parts = text.split("Where the thrust goes (same interval)")
    rows = {ln.split(" | ")[0][2:]: ln.split(" | ") for ln in main.splitlines() if ln.startswith("| ")}
    assert rows["ArduSub 4.7.0-dev (SITL, its own EKF and controllers)"][4] == "70.8"  # kept as it was
    pid = rows["ours: pid"]
    assert pid[1] == "5/5" and float(pid[4]) <= 70.8 and float(pid[2]) <= 0.03  # was 121.8 s
    thrust = rows["ours: pid, WP_YAW_MODE 4 (thrust)"]
    assert thrust[1] == "5/5" and float(thrust[4]) <= 70.8 and float(thrust[2]) <= 0.03
    # nose first 1385 N s, at the 38 deg offset 958
    assert float(thrust[5].rstrip(" |")) <= 1121 < float(pid[5].rstrip(" |"))
    where = {ln.split(" | ")[0][2:]: ln.split(" | ") for ln in parts.splitlines() if ln.startswith("| ours")}
    horiz, vert, jitter, per_m, floor = where["ours: pid"][2:7]
    assert float(horiz) > float(vert) > 0 and float(jitter.split()[0]) < 2.0  # not noise: < 2 % above 0.5 Hz
    assert 0.95 < float(per_m) / float(floor.rstrip(" |")) < 1.15  # nose first: on the drag's floor
    assert "cannot move horizontally" in rows["ours: l1"][1] and "items 2, 3, 4, 5" in rows["ours: l1"][1]
    assert ac.main(["--yaw-modes", "9", "--reuse-ardusub", str(md)]) == 2
    assert "WP_YAW_MODE" in capsys.readouterr().err
    assert ac.main(["--reuse-ardusub", str(tmp_path / "none.md")]) == 2
    assert "cannot read" in capsys.readouterr().err
