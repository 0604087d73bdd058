"""The frame codec: a diffusers ``AutoencoderKL`` — the project's small twin VAE, or any local diffusers VAE folder.

Why a small VAE of our own: the SDXL VAE costs ~0.3 TFLOP per 96×96 frame, which would dominate both training
(latent caching) and every closed-loop round on a 2-core CPU. The twin renders are simple, so a 4-level VAE with
8–64 channels reconstructs them well at 1/8 resolution with 4 latent channels — the same latent layout as SDXL's,
so the DiT does not care which one produced its latents. The latent scale (``scaling_factor``) is measured on the
training frames (1 / std of the latents), as Stable Diffusion did for its 0.18215; the SDXL VAE carries its 0.13025.
"""

from echoarena.wm.vae.card import codec_card
from echoarena.wm.vae.codec import FrameCodec, twin_vae
from echoarena.wm.vae.evaluation import evaluate_vae
from echoarena.wm.vae.training import TwinVAEConfig, load_frames, train_vae

__all__ = ["FrameCodec", "TwinVAEConfig", "codec_card", "evaluate_vae", "load_frames", "train_vae", "twin_vae"]
