"""The ROS message types the ``rosbag`` source reads, as ``.msg`` definitions, and their typestores.

The project's own ``.msg`` texts, written from the field lists of navtech-protocol.md section
11, are registered only for types whose definitions a bag does not carry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

RADAR_FFT_DATA_MSG = """\
std_msgs/Header header
float64 angle
uint16 azimuth
uint16 sweep_counter
uint32 ntp_seconds
uint32 ntp_split_seconds
uint8[] data
uint16 data_length
"""

RADAR_CONFIGURATION_MSG = """\
std_msgs/Header header
uint16 azimuth_samples
uint16 encoder_size
uint16 azimuth_offset
float32 bin_size
uint16 range_in_bins
uint16 expected_rotation_rate
float32 range_gain
float32 range_offset
"""

RADAR_B_SCAN_MSG = """\
sensor_msgs/Image b_scan_img
uint16[] encoder_values
uint64[] timestamps
"""

RADAR_FFT_DATA_MESSAGE = """\
std_msgs/Header header
uint8[] angle
uint8[] azimuth
uint8[] sweep_counter
uint8[] ntp_seconds
uint8[] ntp_split_seconds
uint8[] data
uint8[] data_length
"""

RADAR_CONFIGURATION_MESSAGE = """\
std_msgs/Header header
uint8[] azimuth_samples
uint8[] encoder_size
uint8[] bin_size
uint8[] range_in_bins
uint8[] expected_rotation_rate
"""

NAV_ROSS_FFT_DATA = """\
std_msgs/Header header
float32 angle
uint16 azimuth
uint16 sweepCounter
uint32 size
uint8[] data
"""

NAV_ROSS_HIGH_PRECISION_FFT_DATA = NAV_ROSS_FFT_DATA.replace("uint8[] data", "uint16[] data")

NAV_ROSS_NAV_MSG = """\
float64 range_resolution
uint16 AzimuthSamples
uint16 EncoderSize
uint16 BinSize
uint16 RangeInBins
uint16 ExpectedRotationRate
"""

#: Message type name to .msg text.
MESSAGE_DEFINITIONS: dict[str, str] = {
    "navtech_msgs/msg/RadarFftDataMsg": RADAR_FFT_DATA_MSG,
    "navtech_msgs/msg/RadarConfigurationMsg": RADAR_CONFIGURATION_MSG,
    "navtech_msgs/msg/RadarBScanMsg": RADAR_B_SCAN_MSG,
    "messages/msg/RadarFftDataMessage": RADAR_FFT_DATA_MESSAGE,
    "nav_messages/msg/RadarFftDataMsg": RADAR_FFT_DATA_MESSAGE,
    "messages/msg/RadarConfigurationMessage": RADAR_CONFIGURATION_MESSAGE,
    "nav_ross/msg/FFTData": NAV_ROSS_FFT_DATA,
    "nav_ross/msg/HighPrecisionFFTData": NAV_ROSS_HIGH_PRECISION_FFT_DATA,
    "nav_ross/msg/nav_msg": NAV_ROSS_NAV_MSG,
}

#: The single-channel image type that carries a revolution in the Oxford/Boreas row layout.
IMAGE = "sensor_msgs/msg/Image"


def message_typestore(*, ros2: bool) -> Typestore:
    """A fresh typestore of ROS 2 Humble or ROS 1 Noetic with :data:`MESSAGE_DEFINITIONS` registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store

