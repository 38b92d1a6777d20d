"""The ground side: controller wiring, the Zenoh gateway process and the MAVLink vehicle."""
