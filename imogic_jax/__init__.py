"""imogic_jax: stability-guaranteed reinforcement learning of contact-rich manipulation."""
