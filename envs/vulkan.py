"""Probe for a Vulkan device that SAPIEN can render with.

SAPIEN needs Vulkan even for state-only ManiSkill envs (actors get render materials when they are
built), so a machine without a usable driver cannot run any simulation. This module turns SAPIEN's
low-level errors into one message that says what to do. ``python -m mopa_rl.envs.vulkan`` runs the
probe (``scripts/setup.sh`` uses it).
"""

from __future__ import annotations

import argparse
import sys

# Fragments of the errors SAPIEN/Vulkan raise when no usable render device exists.
_VULKAN_ERROR_MARKERS = (
    "rendering device",
    "vk::createInstanceUnique",
    "ErrorIncompatibleDriver",
    "supported physical device",
    "vulkan",
    "Vulkan",
)

SETUP_HINT = (
    "SAPIEN found no usable Vulkan device, which every ManiSkill env needs (even state-only ones). "
    "Run `make setup` (it installs Mesa >= 25 lavapipe on Debian 12) or install your GPU's Vulkan "
    "driver; Debian 12's own mesa-vulkan-drivers 22.x is too old."
)


class VulkanUnavailableError(RuntimeError):
    """No Vulkan device SAPIEN can render with; the message says how to get one."""


def is_vulkan_error(err: BaseException) -> bool:
    """Whether ``err`` (raised while building a SAPIEN scene) means "no usable Vulkan device"."""
    text = f"{type(err).__name__}: {err}"
    return any(marker in text for marker in _VULKAN_ERROR_MARKERS)


def probe_render_device(device: str = "cpu") -> None:
    """Create a SAPIEN render system on ``device`` ("cpu" = lavapipe, "cuda" = a GPU).

    Raises:
        VulkanUnavailableError: with the original error and :data:`SETUP_HINT`.
    """
    import sapien

    try:
        sapien.render.RenderSystem(sapien.Device(device))
    except RuntimeError as err:
        raise VulkanUnavailableError(f"{SETUP_HINT} (SAPIEN said: {err})") from err


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help='render device: "cpu" or "cuda"')
    parser.add_argument("--quiet", action="store_true", help="only the exit status")
    args = parser.parse_args(argv)
    try:
        probe_render_device(args.device)
    except VulkanUnavailableError as err:
        if not args.quiet:
            print(f"vulkan: unusable: {err}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"vulkan: ok (SAPIEN render device {args.device!r})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
