"""The world model: an IRASim-style latent video DiT with frame-level joint-action conditioning."""
