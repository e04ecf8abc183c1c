"""Runtime helpers of the processes: Zenoh configuration and the process shell."""
