"""The pose network (Eq. 1-2): its input frame, the network, and inference in the worker."""
