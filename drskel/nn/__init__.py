"""The neural core: one network spec for every MLP of drskel, its parameters in flat buffers, derivative jets
written as plain tensor arithmetic (Dr.Jit 1.5 has no nested AD), and the generic Adam fit loop."""
