"""The recorder process: everything on the bus, into an MCAP log."""
