"""ISO-TP for the UDS server on the controller service's own bus, by can-isotp's transport
logic without its threads: the service hands over the frames it received on the diagnostic
IDs (it never reads the bus for ISO-TP, so the control loop's frames are never taken) and
calls ``process`` between cycles; the stack's frames go out through the service's bus."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import can
import isotp

from abs_hil.contract import diagnostics as d

#: can-isotp's parameters, as a classic-CAN ECU's: 8-byte frames padded, no minimum
#: separation between consecutive frames, flow control after every 8 of them.
ISOTP_PARAMS = {
    "tx_padding": d.PADDING,
    "tx_data_min_length": 8,
    "stmin": 0,
    "blocksize": 8,
    "rx_flowcontrol_timeout": 1000,
    "rx_consecutive_frame_timeout": 1000,
}


class IsoTpEndpoint:
    """The server's two ISO-TP channels: physical (request ID -> response ID) and functional
    (single frames on the functional ID); both answer on the response ID."""

    def __init__(self, send: Callable[[can.Message], None], ids: tuple[int, int, int]) -> None:
        request_id, response_id, functional_id = ids
        self.ids = frozenset((request_id, functional_id))
        self._send = send
        self._physical_in: deque[isotp.CanMessage] = deque()
        self._functional_in: deque[isotp.CanMessage] = deque()
        self.physical = self._stack(self._physical_in, request_id, response_id)
        self.functional = self._stack(self._functional_in, functional_id, response_id)
        self.functional_id = functional_id
        self.send_errors = 0

    def _stack(self, inbox: deque, rxid: int, txid: int) -> isotp.TransportLayerLogic:
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rxid, txid=txid)
        return isotp.TransportLayerLogic(
            rxfn=lambda timeout: inbox.popleft() if inbox else None,
            txfn=self._transmit,
            address=address,
            params=ISOTP_PARAMS,
        )

    def _transmit(self, msg: isotp.CanMessage) -> None:
        frame = can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False, dlc=msg.dlc)
        try:
            self._send(frame)
        except can.CanError:
            self.send_errors += 1

    def feed(self, frame: can.Message) -> None:
        """A frame on one of ``ids``, from the service's receive."""
        msg = isotp.CanMessage(arbitration_id=frame.arbitration_id, dlc=frame.dlc, data=bytes(frame.data))
        (self._functional_in if frame.arbitration_id == self.functional_id else self._physical_in).append(msg)

    def process(self) -> list[tuple[bytes, bool]]:
        """Run both stacks once; the complete requests received, each with True if functional."""
        out = []
        for stack, functional in ((self.physical, False), (self.functional, True)):
            stack.process()
            while (payload := stack.recv()) is not None:
                out.append((bytes(payload), functional))
        return out

    def respond(self, payload: bytes) -> None:
        """Queue a response (sent by ``process``, in consecutive frames if it is long)."""
        self.physical.send(payload)
        self.physical.process(do_rx=False)

    @property
    def busy(self) -> bool:
        """A transfer is under way: the service should call ``process`` again soon."""
        return bool(self.physical.transmitting() or self.physical.is_rx_active() or self._physical_in)
