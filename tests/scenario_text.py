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
