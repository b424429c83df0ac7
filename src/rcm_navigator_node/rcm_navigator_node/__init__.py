"""Reasoning navigator policy of RCM and the navigator node."""
