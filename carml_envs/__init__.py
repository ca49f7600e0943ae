"""CARML navigation environments."""
