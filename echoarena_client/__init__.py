"""The EchoArena wire codec and Python client, with no torch dependency (as ``openpi-client`` is to openpi).

``msgpack_numpy``: openpi's msgpack-numpy format, decoded defensively; ``images``: PNG/JPEG on the wire, checked
from the header; ``client``: ``ArenaClient`` for the service. The service (``api``), the policy transports
(``policies``) and users import these; nothing here imports the rest of the project.
"""

from echoarena_client.client import MSGPACK, ArenaClient, ArenaError
from echoarena_client.images import decode_image, encode_image
from echoarena_client.msgpack_numpy import WireFormatError, packb, unpackb

__all__ = [
    "MSGPACK",
    "ArenaClient",
    "ArenaError",
    "WireFormatError",
    "decode_image",
    "encode_image",
    "packb",
    "unpackb",
]
