"""design: certified controller design for delayed multi-agent consensus.

Pure mathematics (arrays in, arrays and result records out) plus a CLI.
"""
