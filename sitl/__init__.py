"""attctl's software-in-the-loop vehicle: plant models, offline experiments, UDP server."""
