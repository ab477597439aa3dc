"""Parametrisations split between the default tier and the slow one."""

import pytest


def tiered(names, default=2):
    """pytest params: the first `default` names in the default tier, the rest slow."""
    return [n if i < default else pytest.param(n, marks=pytest.mark.slow)
            for i, n in enumerate(names)]
