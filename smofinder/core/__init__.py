"""The shared low-level modules below every layer: constants, errors, clock, faults, compiled kernels, the worker pool backend."""
