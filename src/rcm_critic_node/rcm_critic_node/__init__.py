"""Matching critic (speaker) of RCM and the critic node."""
