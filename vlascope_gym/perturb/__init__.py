"""The seven LIBERO-Plus shift types as Gymnasium wrappers."""
