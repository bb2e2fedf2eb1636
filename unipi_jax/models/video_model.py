"""The planner and temporal SR network as one flax module: text encoder + video U-Net.

`ConditionalVideoModel` is what the planner and the temporal super-resolution
model train and what sampling calls: it takes the raw text condition (token ids
and mask, or cached embeddings from a frozen encoder), encodes it with the
jointly trained text encoder (whose parameters live under `text_encoder` in the
same parameter tree) and calls the U-Net.

Null condition: classifier-free guidance drops the text only (ids zero, mask
all False; the first frame and low-res clip are kept, see
diffusion.guidance.null_text); the encoded text is then multiplied by zero and
the U-Net's cross-attention sees only its learned null token.
"""
from typing import Any, Optional

import flax.linen as nn


class ConditionalVideoModel(nn.Module):
  """Denoiser `(z_t, logsnr, cond) -> output` with the text encoder inside.

  Attributes:
    unet: the video denoiser, `unet(z_t, logsnr, cond, train=...)` with cond keys
      "text" [B, L, D], "text_mask" [B, L], "first_frame" [B, H, W, C] and, for
      temporal super-resolution, "lowres" [B, T_lo, H, W, C].
    text_encoder: `text_encoder(ids, mask) -> [B, L, D]`, or None when the
      condition already carries embeddings (frozen encoder, cached).
  """
  unet: nn.Module
  text_encoder: Optional[nn.Module] = None

  @nn.compact
  def __call__(self, z_t, logsnr, cond: dict[str, Any], *, train: bool = False):
    cond = dict(cond)
    mask = cond["text_mask"]
    if "text_ids" in cond:
      if self.text_encoder is None:
        raise ValueError("cond has 'text_ids' but the model has no text encoder; "
                         "pass cached embeddings as cond['text'] instead")
      emb = self.text_encoder(cond.pop("text_ids"), mask.astype(bool))
    else:
      emb = cond["text"]
    cond["text"] = emb * mask[..., None].astype(emb.dtype)
    return self.unet(z_t, logsnr, cond, train=train)

