"""HACo policy package (haptic encoder, CGM, flow matching): built in a later issue."""

__all__: list[str] = []
