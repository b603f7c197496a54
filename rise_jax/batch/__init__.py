"""Batches of draws: uncertainty draws, the Monte Carlo vmapped over them, devices, statistics."""
