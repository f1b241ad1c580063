# @package _global_
# The project's readings of the paper (the defaults): nothing changed. See README "Interpretation ledger".
