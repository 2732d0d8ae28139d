"""``enuvo-gen certify``: Monte-Carlo certification of the exported controller over sampled robots (docs/certify.md)."""

__all__: list[str] = []
