"""Pictures: the Mitsuba sphere-tracing integrator, slice stacks (EXR + previews), 3D figures and 2D drawings."""
