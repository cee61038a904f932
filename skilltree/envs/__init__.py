"""Environments: MiniKitchen (built in) and adapters."""
