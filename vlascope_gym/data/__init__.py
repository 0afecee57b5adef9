"""The rollout store: one HDF5 file per rollout."""
