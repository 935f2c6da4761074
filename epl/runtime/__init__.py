"""Running a node as a process: set-up (logging, GIL, real-time), the loop, the status file and
the MN's control socket. Every appliance uses it the same way (docs/DESIGN.md)."""
