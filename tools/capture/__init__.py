"""Looking at the wire: the tap, and the Wireshark dissector (``wireshark/``)."""
