"""The UV sensor array: serial reader, stream, pty port, simulated bar, recordings, its CLI."""
