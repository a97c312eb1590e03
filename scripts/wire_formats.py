"""Per-frame sizes of other face-streaming formats, built or cited, for the bandwidth table.

Measured here (built in the same run):

* VMC protocol: an OSC bundle of one ``/VMC/Ext/Blend/Val (string){name}
  (float){value}`` message per blendshape plus ``/VMC/Ext/Blend/Apply``, as
  the VMC Marionette specification lays out (https://protocol.vmc.info/english,
  "Marionette" spec). Built with python-osc for the 52 ARKit blendshape names.
* Video: the performer video itself, encoded by OpenCV's VideoWriter.

Cited (not measured; the numbers are the sources'):

* Apple ARKit through Epic's Live Link Face app: a UDP packet of version (1 B),
  frame time (16 B), blendshape count (1 B), 61 float32 blendshapes, subject
  name and device id; 264 bytes at least, 774 at most, from the packet-size
  constants in Unreal Engine's AppleARKitLiveLinkSource.cpp as summarised by the
  LLV project (https://github.com/think-biq/LLV, readme "Frame layout").
* MPEG-4 face animation parameters (FAPs): about 70 bits a frame, under
  2 kbit/s at 25 frames/s, with FAP interpolation (Lavagetto and Pockaj, "An
  efficient use of MPEG-4 FAP interpolation for facial animation at 70
  bits/frame", IEEE Trans. CSVT 11(10), 2001, pp. 1085-1097); the MPEG-4 face
  and body animation overview by Capin, Petajan et al., "Very low bitrate
  coding of virtual human animation in MPEG-4", states bit rate requirements
  "as low as 1 Kbit/second" (abstract, semanticscholar.org).
"""

from __future__ import annotations

from interop.blendshapes import ARKIT_NAMES as ARKIT_BLENDSHAPES

assert len(ARKIT_BLENDSHAPES) == 52

IPV4_UDP_HEADERS = 20 + 8  # IPv4 header without options + UDP header

LIVE_LINK_FACE_MIN_BYTES = 264  # cited, see module docstring
LIVE_LINK_FACE_MAX_BYTES = 774
FAP_BITS_PER_FRAME = 70  # cited: Lavagetto and Pockaj 2001
FAP_FPS = 25


def vmc_bundle_bytes(names=ARKIT_BLENDSHAPES, value: float = 0.5) -> int:
    """UDP payload of one VMC blendshape frame: a bundle of Val messages and one Apply."""
    try:
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder
    except ImportError:
        raise RuntimeError("python-osc is not installed (pip install 'facecast[vmc]')") from None
    b = OscBundleBuilder(IMMEDIATELY)
    for n in names:
        m = OscMessageBuilder("/VMC/Ext/Blend/Val")
        m.add_arg(n)
        m.add_arg(float(value), "f")
        b.add_content(m.build())
    b.add_content(OscMessageBuilder("/VMC/Ext/Blend/Apply").build())
    return len(b.build().dgram)


def vmc_messages_bytes(names=ARKIT_BLENDSHAPES) -> tuple[int, int]:
    """(datagrams, total payload bytes) when each message is its own datagram (no bundle)."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    total = 0
    for n in names:
        m = OscMessageBuilder("/VMC/Ext/Blend/Val")
        m.add_arg(n)
        m.add_arg(0.5, "f")
        total += len(m.build().dgram)
    total += len(OscMessageBuilder("/VMC/Ext/Blend/Apply").build().dgram)
    return len(names) + 1, total
