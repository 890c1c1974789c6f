"""The face of the stack: the command line, the scan and eval runners, the launcher, benches."""
