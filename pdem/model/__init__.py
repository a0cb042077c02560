"""The scene resolved once: scaled materials, the pair table of the contact law and the
sub-model ids the kernels read."""
