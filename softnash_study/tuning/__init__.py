"""Personalised softness: tune tau per participant online (see docs/tuning.md)."""

from softnash_study.errors import InputError


def refuse_adaptive(protocol, path, command: str) -> None:
    """Sessions and whole-study simulations do not run a tuning block yet: refuse it rather than
    silently running only the fixed modes (docs/tuning.md, "Status")."""
    if getattr(protocol, "tuning", None) is not None:
        raise InputError(f"{path}: tuning: adaptive protocols are not run by `softnash {command}` yet "
                         "(docs/tuning.md); remove the tuning block to run the fixed modes")
