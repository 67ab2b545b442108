"""The harness: `relay-sim` and the tools that run and evaluate missions.

The only package that imports both `companion` and the world stand-ins.
"""
