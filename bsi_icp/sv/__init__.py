"""The paper's framework: matrices with bounded singular values (sections 4-6.1).

Imports nothing from the rest of ``bsi_icp`` except :mod:`bsi_icp.errors`.
"""
