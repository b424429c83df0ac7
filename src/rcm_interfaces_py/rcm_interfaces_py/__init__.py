"""Message types, codecs, topic names and QoS of the RCM navigation stack."""
