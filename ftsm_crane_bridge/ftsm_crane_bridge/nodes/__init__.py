"""The serial bridge node and the shell around the session: the reader thread and the port."""
