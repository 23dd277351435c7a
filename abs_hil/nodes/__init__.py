"""The nodes and the loops that drive them: the controller service, the plant's CAN node, the
offline loop with the shared record of a stop, bus selection, recording, realtime helpers."""
