"""Outputs to the avatar apps performers already use, shared by the tracker daemon and the client.

- :mod:`interop.blendshapes`: facecast parameters -> ARKit / VRM weights and head rotation, and
  the TOML tuning file every output reads.
- :mod:`interop.vmc`: VMC protocol (OSC over UDP): VSeeFace, VNyan, Warudo, EVMC4U, ...
- :mod:`interop.ifacialmocap`: the iFacialMocap text-over-UDP format (VSeeFace, VNyan, Warudo,
  VMagicMirror, VRCFaceTracking).
- :mod:`interop.vtube_studio`: a VTube Studio plugin over its public WebSocket API.
- :mod:`interop.livelink`: Live Link Face packets for Unreal Engine and MetaHumans.
- :mod:`interop.measured`: what was measured in a frame, and what outputs do with the rest.
- :mod:`interop.outputs`: paced, non-blocking output workers the daemon hands its frames to.

Encoders are pure functions (arrays in, bytes or dicts out); the senders are thin I/O at the edge.
"""
