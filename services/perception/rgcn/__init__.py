"""The relation network (RGCN): the scene graph it reads, the network, and inference in the worker."""
