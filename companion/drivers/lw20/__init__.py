"""LightWare LW20/C (≡ SF20/C) laser rangefinder: pure codecs (MMI, LWNX), scan assembly,
and the asyncio serial driver. See docs/lw20.md and research/protocols.md §1."""
