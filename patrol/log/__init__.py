"""The MCAP log: writer, reader, Foxglove scene, contract check and recovery of a cut log."""
