"""`led_detector`: /camera/image_raw -> /leds/points, the LED barycenters of each image (leds.py).

One geometry_msgs/PolygonStamped per valid image, header copied from the image: one point per blob,
x = u, y = v [px, OpenCV pixel centres], z = equivalent blob area [px], largest first. An image
without LEDs gives an empty polygon (so the pose estimator can say why there is no pose); a
malformed image (empty, wrong size or step, unsupported encoding) or one of more than `max_pixels`
pixels (checked on the header, before the data) gives nothing and a throttled warning.
Blobs touching the image border or looking like two merged LEDs are left out unless
`publish_flagged` (their barycenters are not LED centres).

QoS: the image subscription is sensor-data (best effort, volatile) with depth 10 by default, so
that it matches reliable and best-effort cameras alike. Best effort may lose a large image now and
then (a lost DDS fragment loses the sample); a lockstep run, where every frame must be answered,
can set `image_qos: reliable` (the simulator publishes reliable). The points publisher is
reliable, depth 10, which best-effort and reliable subscribers both accept.
"""
from __future__ import annotations

import sys

import cv2
import numpy as np
from geometry_msgs.msg import Point32, PolygonStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from pbvs_ros import names
from pbvs_ros.nodes._first_readers import FirstReaders
from pbvs_ros.nodes._ros import GuardedNode, Param, declare, main_for
from pbvs_ros.nodes._throttle import ThrottledWarnings
from pbvs_ros.perception.leds import ENCODINGS, DetectorConfig, detect_image

_DEFAULT = DetectorConfig()
PARAMS = [
    Param("threshold", _DEFAULT.threshold, "fixed threshold [grey level, 0-255]; 0 = automatic", 0, 255),
    Param("auto_fraction", _DEFAULT.auto_fraction, "automatic threshold: background + fraction * (peak - background) [-]", 0.01, 0.99),
    Param("min_contrast", _DEFAULT.min_contrast, "peak - background below this: no LED in the frame [grey levels]", 0, 255),
    Param("min_area", _DEFAULT.min_area, "smallest blob [px above threshold]; smaller is noise", 1, 1_000_000),
    Param("max_area", _DEFAULT.max_area, "largest blob [px above threshold]; larger is not an LED", 1, 100_000_000),
    Param("max_blobs", _DEFAULT.max_blobs, "keep at most this many blobs, the largest [-]", 1, 1000),
    Param("margin", _DEFAULT.margin, "ring around a blob included in its barycenter [px]", 0, 20),
    Param("max_elongation", _DEFAULT.max_elongation, "blob elongation above which it is flagged merged [-]", 1.0, 100.0),
    Param("publish_flagged", False, "also publish blobs touching the border or merged (biased barycenters)"),
    Param("max_pixels", 4096 * 4096, "larger images (width * height) are refused unread: one would hold the node "
          "for seconds and gigabytes [px]", 1, 2**62),
    Param("image_qos", "sensor_data", "image subscription: sensor_data (best effort, any camera) or reliable "
          "(no frame lost; needs a reliable publisher); read at start", read_only=True, choices=("sensor_data", "reliable"), per_run=True),
]

IMAGE_QOS = {
    reliability: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=policy, durability=DurabilityPolicy.VOLATILE)
    for reliability, policy in (("sensor_data", ReliabilityPolicy.BEST_EFFORT), ("reliable", ReliabilityPolicy.RELIABLE))
}
POINTS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)


def detector_config(values: dict) -> DetectorConfig:
    """DetectorConfig from parameter values; ValueError with the reason if invalid."""
    config = DetectorConfig(
        threshold=int(values["threshold"]),
        auto_fraction=float(values["auto_fraction"]),
        min_contrast=int(values["min_contrast"]),
        min_area=int(values["min_area"]),
        max_area=int(values["max_area"]),
        max_blobs=int(values["max_blobs"]),
        margin=int(values["margin"]),
        max_elongation=float(values["max_elongation"]),
    )
    config.validate()
    return config


def image_array(msg: Image, max_pixels: int) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8 view of an Image's data; ValueError if empty, too large or inconsistent.

    The header (size, encoding, step) is checked before the data is touched, so that an image of
    more than `max_pixels` costs nothing beyond its reception.
    """
    if msg.height == 0 or msg.width == 0:
        raise ValueError(f"empty image ({msg.width}x{msg.height})")
    if msg.width * msg.height > max_pixels:
        raise ValueError(f"image of {msg.width}x{msg.height} = {msg.width * msg.height} pixels is above max_pixels = {max_pixels}")
    if msg.encoding not in ENCODINGS:
        raise ValueError(f"unsupported encoding {msg.encoding!r} (use one of {', '.join(ENCODINGS)})")
    channels = 1 if msg.encoding == "mono8" else 3
    row_bytes = msg.width * channels
    if msg.step and msg.step < row_bytes:
        raise ValueError(f"step of {msg.step} bytes is shorter than a {msg.encoding} row: step must be at least "
                         f"width * channels = {msg.width} * {channels} = {row_bytes} bytes")
    step = msg.step or row_bytes
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size < step * msg.height:
        raise ValueError(f"data of {data.size} bytes is shorter than height * step = {msg.height} * {step} = {step * msg.height} bytes")
    rows = data[: step * msg.height].reshape(msg.height, step)[:, :row_bytes]
    return rows if channels == 1 else rows.reshape(msg.height, msg.width, 3)


class LedDetector(GuardedNode):
    def __init__(self) -> None:
        super().__init__("led_detector")
        self.warnings = ThrottledWarnings(self.get_logger())
        # OpenCV's thread pool: an image of a few LEDs is too small a job to split, and the pool's
        # hand-offs (its worker spinning while it waits) cost the node more CPU than they save
        cv2.setNumThreads(1)
        self.values = declare(self, PARAMS)
        self.config = detector_config(self.values)
        self.points_out = FirstReaders(self, PolygonStamped, names.LED_POINTS, POINTS_QOS)  # the first points wait for their readers
        if self.values["image_qos"] not in IMAGE_QOS:
            raise ValueError(f"image_qos must be one of {', '.join(IMAGE_QOS)}, got {self.values['image_qos']!r}")
        self.create_subscription(Image, names.IMAGE, self.on_image, IMAGE_QOS[self.values["image_qos"]])
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(self.after_set_parameters)

    def on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        candidate.update({p.name: p.value for p in parameters})
        try:
            detector_config(candidate)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def after_set_parameters(self, parameters: list[Parameter]) -> None:
        self.values.update({p.name: p.value for p in parameters})
        self.config = detector_config(self.values)

    def on_image(self, msg: Image) -> None:
        try:
            blobs = detect_image(image_array(msg, self.values["max_pixels"]), msg.encoding, self.config)
        except ValueError as error:
            self.warnings.warn(f"image {error}", f"image refused: {error}")
            return
        if not self.values["publish_flagged"]:
            blobs = [b for b in blobs if not b.flagged]
        points = PolygonStamped()
        points.header = msg.header
        points.polygon.points = [Point32(x=float(b.u), y=float(b.v), z=float(b.area)) for b in blobs]
        self.points_out.publish(points)


main = main_for(LedDetector)

if __name__ == "__main__":
    sys.exit(main())
