"""The ``pdg`` command-line tool: puts the guidance service, vehicle and protocol together."""
