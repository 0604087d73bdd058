"""Put a decoder fine-tune into a trained world model.

A world model's DiT was trained on its codec's latents, which its encoder alone decides (``latent_fingerprint``).
A codec whose decoder was fine-tuned from that encoder (``echoarena train-vae --init … --decoder-only``, GameNGen's
decoder fine-tune) therefore decodes the same DiT's latents without retraining it: the frames get sharper, the
rounds (which chain latents, never frames) are untouched. Any other codec is refused by name — its latents are not
the ones the DiT knows.

The swap is recorded in the model's ``echoarena.json`` (``decoder_swaps``) and card, and it drops the fidelity
report: those frames were decoded by the old decoder, so they no longer describe the folder (rerun ``echoarena
fidelity --card``). The model's id (a digest of its files) changes with it, as it must: the arena's frames change.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from echoarena.wm.fidelity import with_fidelity_section
from echoarena.wm.model_files import MODEL_FORMAT, model_folder

__all__ = ["swap_decoder", "FIDELITY_FILES"]

FIDELITY_FILES = ("fidelity.json", "fidelity.png", "fidelity-frames.jpg")


def _weights_digest(folder: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for f in sorted(p for p in folder.iterdir() if p.suffix in (".safetensors", ".bin")):  # either weight format
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def swap_decoder(model: str | Path, vae: str | Path, command: str = "", commit: str = "") -> dict:
    """Replace ``model``'s codec (its ``vae/``) by ``vae``, whose encoder side must be the model's own. Returns the
    record written into ``echoarena.json``; raises ValueError naming the field when either folder is not what it
    should be, before anything in ``model`` changes."""
    from diffusers import AutoencoderKL

    from echoarena.wm.vae.codec import latent_fingerprint

    folder, vae = model_folder(model), Path(vae)
    meta_path = folder / "echoarena.json"
    if not meta_path.is_file():
        raise ValueError(f"--model {model}: not an exported world model (no echoarena.json)")
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != MODEL_FORMAT:
        raise ValueError(f"--model {model}: not an EchoArena world model (format {meta.get('format')!r})")
    if not (vae / "config.json").is_file():
        raise ValueError(f"--vae {vae}: not a diffusers AutoencoderKL folder (no config.json)")
    if vae.resolve() == (folder / "vae").resolve():
        raise ValueError(f"--vae {vae}: that is the model's own codec folder; name the fine-tuned codec")
    old = AutoencoderKL.from_pretrained(folder / "vae", low_cpu_mem_usage=False)
    try:
        new = AutoencoderKL.from_pretrained(vae, low_cpu_mem_usage=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"--vae {vae}: not a loadable AutoencoderKL ({e})") from None
    was, now = latent_fingerprint(old), latent_fingerprint(new)
    if was != now:
        raise ValueError(
            f"--vae {vae}: its encoder side (latent fingerprint {now}) is not the model's ({was}): the DiT was trained "
            f"on that encoder's latents. Only a decoder fine-tuned from it can go in (`echoarena train-vae --init "
            f"{folder / 'vae'} --decoder-only …`); another codec needs the world model retrained on its latents"
        )
    if _weights_digest(vae) == _weights_digest(folder / "vae"):
        raise ValueError(f"--vae {vae}: the same weights as {folder / 'vae'}; nothing to swap")
    held_out = None
    card = vae / "README.md"
    if card.is_file():  # the codec card's own held-out line, so the model card says what the decoder was measured at
        m = re.search(r"## Held-out round trip\n(.+)", card.read_text())
        held_out = m.group(1).strip() if m else None
    record = {
        "vae": str(vae),
        "latent_fingerprint": now,
        "decoder_weights": _weights_digest(vae),
        "replaced_weights": _weights_digest(folder / "vae"),
        "held_out": held_out,
        "command": command,
        "commit": commit,
    }
    staged = folder / "vae.swap"  # copy first, then swap folders: a failure leaves the old codec in place
    shutil.rmtree(staged, ignore_errors=True)
    shutil.copytree(vae, staged)
    shutil.rmtree(folder / "vae")
    staged.rename(folder / "vae")
    meta.setdefault("decoder_swaps", []).append(record)
    meta_path.write_text(json.dumps(meta, indent=1))
    for name in FIDELITY_FILES:
        (folder / name).unlink(missing_ok=True)
    readme = folder / "README.md"
    if readme.is_file():
        text = readme.read_text()
        line = (
            f"- Decoder replaced by `{vae}`'s (a decoder-only fine-tune of this codec: the same encoder, latent "
            f"fingerprint {now}), with `{command or 'swap_decoder'}`"
            + (f" at commit `{commit}`" if commit else "")
            + (f"; its card: {held_out}" if held_out else "")
        )
        text = text.replace("\n\n## Metrics", f"\n{line}\n\n## Metrics", 1) if "\n\n## Metrics" in text else text + line
        text = with_fidelity_section(
            text,
            "Not measured since the decoder was replaced: `echoarena fidelity --model THIS_FOLDER --data … --card` "
            "writes it here.",
        )
        readme.write_text(text)
    return record
