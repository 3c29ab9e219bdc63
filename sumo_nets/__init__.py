"""Shipped SUMO scenarios: plain XML network sources and one scenario YAML each."""
