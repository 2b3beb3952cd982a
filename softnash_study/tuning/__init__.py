"""Personalised softness: tune tau per participant online (see docs/tuning.md)."""
