"""The frame ring: every env's last K frames, written once each.

The buffer holds K slots of C channels (C = 1 grey, 3 RGB). A step writes its frame into the slot after the newest
one, counting down (slot e - 1 mod K), so the frames newest first are slots e, e + 1, ..., K - 1, 0, ..., e - 1
for the newest slot e, a count the host keeps. A shifting ring (slot k <- k - 1, then the new frame into slot 0)
would read and write every older frame on each step; here the cast writes one frame, and the copy into the
policy's observation (``frames_into``) puts them in order.
"""

from __future__ import annotations

import torch
import warp as wp


class FrameRing:
    """The ring over ``buffer`` [N, K C, H, W] (zeroed by the caller): ``newest`` is the slot of the last frame.
    ``advance`` before a step writes its frame, ``first(e)`` is slot e's first channel (where a kernel writes)."""

    def __init__(self, buffer: wp.array, num_frames: int, channels: int):
        self.num_frames, self.channels = int(num_frames), int(channels)
        if buffer.shape[1] != self.num_frames * self.channels:
            raise ValueError(f"FrameRing: the buffer has {buffer.shape[1]} channels, want {num_frames} x {channels}")
        self.newest = 0
        self.buffer = wp.to_torch(buffer)

    def first(self, slot: int) -> int:
        """The buffer channel a kernel writes slot ``slot``'s first channel into."""
        return slot * self.channels

    def advance(self) -> int:
        """The slot the next frame goes into (now the newest)."""
        self.newest = (self.newest - 1) % self.num_frames
        return self.newest

    def slot_view(self, slot: int) -> torch.Tensor:
        """[N, C, H, W]: slot ``slot`` of the buffer (a view)."""
        c = self.channels
        return self.buffer[:, slot * c:(slot + 1) * c]

    def frames_into(self, out: torch.Tensor) -> torch.Tensor:
        """Copy the last K frames, newest first, into ``out`` [N, K C, H, W] (no allocation); returns ``out``."""
        split = (self.num_frames - self.newest) * self.channels  # slots newest .. K - 1, then 0 .. newest - 1
        out[:, :split].copy_(self.buffer[:, self.newest * self.channels:])
        if split < out.shape[1]:
            out[:, split:].copy_(self.buffer[:, :self.newest * self.channels])
        return out

    def load(self, src: FrameRing, ids: torch.Tensor) -> None:
        """Every env's frames from envs ``ids`` (on ``src``'s device, one per env here) of ``src``, a ring of the same
        K and C: its slots as they stand, and its newest slot."""
        self.buffer.copy_(src.buffer[ids])
        self.newest = src.newest
