"""Shipped data, installed as ``visemecap.configs``: the paper's tables, boards, rig configs.

No code lives here; :mod:`visemecap.paths` finds the folder through this package, so the same
lookup works in a checkout, an editable install and a wheel.
"""
