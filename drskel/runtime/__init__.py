"""Runtime: the one owner of global state — the Dr.Jit backend, its thread count and the libLLVM it loads."""
