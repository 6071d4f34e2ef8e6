"""A real flight controller (and a DVL behind it) as the autopilot's sensor board.

`link` (the MAVLink connection, any endpoint), `decode` (message -> samples, pure), `profiles` (ArduSub's and
PX4's streams and rates), `clock` (the board's time base -> host monotonic time), `dvl` (the DVL's messages
-> navigation fixes), `streams` (achieved rates, requests, pre-arm), `source` (BoardSource, the
SensorSource). The PWM thrusters through the same board are autopilot.io.pwm_sink.
"""
