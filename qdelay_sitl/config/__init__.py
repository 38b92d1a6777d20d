"""Configuration: strict TOML reading (``strict``), the shipped configs and the lookup of names
through the config layers (``paths``), scenarios (``scenarios``) and the SITL process configs (``sitl``)."""
