"""Experiments: batched studies built on the simulator (string stability sweeps, ...).

Each module exposes plain functions returning arrays / pandas tables and writes its outputs
atomically; the CLI commands in mixedplatoon.commands are thin wrappers around them.
"""
