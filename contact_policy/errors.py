"""Errors that contact_policy raises on purpose: bad datasets, observations, configs and checkpoints."""

from __future__ import annotations


class ContactPolicyError(ValueError):
    """Base of every error the contact policy raises for bad input; callers may print it in one line."""


class PolicyConfigError(ContactPolicyError):
    """A preset, variant or config value that does not exist or does not fit together."""


class DatasetError(ContactPolicyError):
    """A demonstration store that lacks arrays, has inconsistent lengths or holds non-finite values."""


class ObservationError(ContactPolicyError):
    """An observation handed to the policy with a wrong shape, dtype or non-finite values."""


class CheckpointError(ContactPolicyError):
    """A checkpoint that is missing, unreadable or made for another config."""
