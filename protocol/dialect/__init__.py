"""The pdg MAVLink dialect: pdg.xml and its mavgen output."""
