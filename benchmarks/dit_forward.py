"""DiT forward pass of the default ActionDiT config: median time and achieved GFLOP/s at several batch sizes.

python -m benchmarks.dit_forward --batches 1,16
"""

from __future__ import annotations

import torch

from benchmarks.common import median_time, parser
from echoarena.wm.dit import ActionDiT


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--batches", default="1,16")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.manual_seed(0)
    m = ActionDiT().eval()
    cfg = m.config
    flops = m.flops_per_sample()
    print(f"params {sum(p.numel() for p in m.parameters()) / 1e6:.1f}M, {flops / 1e9:.1f} GFLOP per sample")
    for B in (int(b) for b in args.batches.split(",")):
        x = torch.randn(B, cfg.num_frames, cfg.num_views, cfg.in_channels, cfg.latent_height, cfg.latent_width)
        a, t = torch.randn(B, cfg.num_frames - 1, cfg.action_dim), torch.full((B,), 500)
        with torch.no_grad():
            med = median_time(lambda x=x, t=t, a=a: m(x, t, a), args.repeats)
        print(f"batch {B}: median {med * 1e3:.0f} ms, {flops * B / med / 1e9:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
