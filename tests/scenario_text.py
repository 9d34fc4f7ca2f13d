"""The paper's vehicle and mission as scenario TOML, for tests that write their own cases."""

PAPER_VEHICLE_AND_MISSION = """\
[vehicle]
wet_mass_kg = 56000.0
propellant_kg = 16000.0
isp_s = 360.0
fx_max_n = 2.0e6
fz_max_n = 0.5e6

[mission]
tf_s = 50.0
zf_m = 0.5
glide_slope_deg = 60.0
gravity_m_s2 = 3.7114
"""

SHORT_APPROACH = (
    PAPER_VEHICLE_AND_MISSION.replace("tf_s = 50.0", "tf_s = 6.0")
    + """
[[cases]]
id = 1
name = "the last seconds of a descent"
initial_states = [
  { rx_m = 8.0, rz_m = 50.0, vx_m_s = -1.5, vz_m_s = -8.0 },
  { rx_m = -6.0, rz_m = 50.0, vx_m_s = 1.0, vz_m_s = -7.0 },
]
"""
)
"""The last 6 s of a descent, two landers: for tests that must fly in realtime."""
