<?xml version="1.0"?>
<mavlink>
  <!-- Mars powered-descent guidance (pdg) dialect.                                   -->
  <!-- Adds what common.xml lacks: vehicle mass and propellant, thrust limits,        -->
  <!-- exhaust velocity, the mission, and guidance diagnostics.                       -->
  <!-- Private message id range: 52500 - 52599 (no clash with the dialects shipped    -->
  <!-- with pymavlink; csAirLink holds 52000 - 52099).                                -->
  <!-- Regenerate protocol/dialect/generated/pdg.py with protocol/dialect/regenerate.py -->
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <!-- PROTOCOL_VERSION is in the upstream minimal.xml, but not in the copy that the pinned -->
    <!-- pymavlink ships; the same fields in the same order give the same CRC_EXTRA.          -->
    <message id="300" name="PROTOCOL_VERSION">
      <description>The MAVLink versions a system speaks: the answer to MAV_CMD_REQUEST_PROTOCOL_VERSION (MAVLink protocol-version microservice).</description>
      <field type="uint16_t" name="version">The MAVLink version in use, times 100 (200 for MAVLink 2).</field>
      <field type="uint16_t" name="min_version">The oldest MAVLink version spoken, times 100.</field>
      <field type="uint16_t" name="max_version">The newest MAVLink version spoken, times 100.</field>
      <field type="uint8_t[8]" name="spec_version_hash">First 8 bytes of the git hash of the message definitions; zeros when unknown.</field>
      <field type="uint8_t[8]" name="library_version_hash">First 8 bytes of the git hash of the MAVLink library; zeros when unknown.</field>
    </message>
    <message id="52500" name="PDG_MASS">
      <description>Vehicle mass and remaining propellant. Sent with, and stamped like, the LOCAL_POSITION_NED it accompanies; the pair is one state sample.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sim time of the state sample, equal to the time_boot_ms of the accompanying LOCAL_POSITION_NED.</field>
      <field type="float" name="mass_kg" units="kg">Total vehicle mass.</field>
      <field type="float" name="propellant_kg" units="kg">Remaining propellant mass.</field>
    </message>
    <message id="52501" name="PDG_VEHICLE">
      <description>One-time announcement of the vehicle's limits. Doubles, so the guidance gets the vehicle's parameters bit-exact. Sent with PDG_MISSION.</description>
      <field type="double" name="wet_mass_kg" units="kg">Initial (wet) mass.</field>
      <field type="double" name="dry_mass_kg" units="kg">Mass with no propellant.</field>
      <field type="double" name="exhaust_velocity_m_s" units="m/s">Effective exhaust velocity (Isp times g0).</field>
      <field type="double" name="fx_max_n" units="N">Largest downrange thrust magnitude.</field>
      <field type="double" name="fz_max_n" units="N">Largest vertical thrust.</field>
    </message>
    <message id="52502" name="PDG_MISSION">
      <description>One-time announcement of the mission, in the guidance's 2-D frame (x downrange, z up, origin at the landing site). Sent with PDG_VEHICLE.</description>
      <field type="double" name="tf_s" units="s">Final time.</field>
      <field type="double" name="zf_m" units="m">Final altitude.</field>
      <field type="double" name="glide_slope_rad" units="rad">Glide-slope cone angle.</field>
      <field type="double" name="gravity_m_s2" units="m/s/s">Gravity magnitude.</field>
      <field type="double" name="target_x_m" units="m">Downrange position of the target.</field>
      <field type="double" name="dt_s" units="s">Control step.</field>
    </message>
    <message id="52503" name="PDG_GUIDANCE_DIAG">
      <description>What the guidance law reports with each setpoint.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Sim time of the state the setpoint answers.</field>
      <field type="float" name="residual">Law residual (e.g. HJB residual); NaN when the law has none.</field>
      <field type="uint32_t" name="rejected_total">States rejected so far by the guidance input checks.</field>
    </message>
  </messages>
</mavlink>
