"""The live link: OpenIGTLink transport and message mapping, on top of the controller.

``crc64`` (checksum), ``header`` (58-byte header, time stamps, WireError), ``messages`` (bodies),
``codec`` (whole messages, v2 bodies read), ``stream`` (bytes to messages, bad ones skipped),
``inbox`` (latest-reading-wins queue), ``connection`` (client and server links), ``devices``
(device names, frames and units on the wire).
"""
