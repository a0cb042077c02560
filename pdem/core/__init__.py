"""Physics only: materials and their mixing, damping, the contact law and its SIMD blocks, walls,
neighbour lists, force accumulation, integration and the time-step limits. Stateless Numba
kernels and the small pure functions around them; nothing here knows the scene format."""
