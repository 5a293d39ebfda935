import numpy as np
import pytest

from loopgnn_ros.core.sync import ApproximateTimePairer

MS = 1_000_000


def _interleave(streams: dict[str, list[int]]) -> list[tuple[str, int, int]]:
    msgs = [(name, stamp, stamp) for name, stamps in streams.items() for stamp in stamps]
    return sorted(msgs, key=lambda m: m[1])


def test_nearest_partner_within_slop_with_faster_odometry() -> None:
    images = [i * 100 * MS for i in range(10)]
    odom = [i * 50 * MS + 3 * MS for i in range(20)]  # 2x rate, 3 ms after the images
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(["image", "odom"], slop_ns=20 * MS)
    matches = pairer.push_many(_interleave({"image": images, "odom": odom}))
    matches += pairer.flush()
    assert [m.stamp_ns for m in matches] == images
    assert all(m.offset_ns("odom") == 3 * MS for m in matches)
    assert all(m.items["odom"] == m.stamps["odom"] for m in matches)
    assert pairer.stats.matched == 10
    assert pairer.stats.dropped == 0


def test_emits_only_when_decidable() -> None:
    pairer: ApproximateTimePairer[str] = ApproximateTimePairer(["image", "odom"], slop_ns=30 * MS)
    assert pairer.push("odom", 90 * MS, "o90") == []
    assert pairer.push("image", 100 * MS, "i100") == []  # an odom nearer than 10 ms may still come
    out = pairer.push("odom", 105 * MS, "o105")
    assert len(out) == 1
    assert out[0].items == {"image": "i100", "odom": "o105"}


def test_prefers_earlier_partner_when_nearer() -> None:
    pairer: ApproximateTimePairer[str] = ApproximateTimePairer(["image", "odom"], slop_ns=30 * MS)
    pairer.push("odom", 98 * MS, "o98")
    pairer.push("image", 100 * MS, "i100")
    out = pairer.push("odom", 120 * MS, "o120")
    assert out[0].items["odom"] == "o98"


def test_three_streams_and_unmatched_pivot_counted() -> None:
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(["image", "odom", "gt"], slop_ns=10 * MS)
    msgs = _interleave(
        {
            "image": [0, 100 * MS, 200 * MS],
            "odom": [2 * MS, 102 * MS, 202 * MS],
            "gt": [1 * MS, 150 * MS, 199 * MS],  # no gt within 10 ms of the image at 100 ms
        }
    )
    matches = pairer.push_many(msgs) + pairer.flush()
    assert [m.stamp_ns for m in matches] == [0, 200 * MS]
    assert matches[1].stamps == {"image": 200 * MS, "odom": 202 * MS, "gt": 199 * MS}
    assert pairer.stats.matched == 2
    assert pairer.stats.unmatched == 1
    assert pairer.stats.dropped == 1


def test_secondary_message_may_serve_two_pivots() -> None:
    pairer: ApproximateTimePairer[str] = ApproximateTimePairer(["image", "odom"], slop_ns=60 * MS)
    pairer.push("image", 0, "i0")
    pairer.push("image", 100 * MS, "i100")
    out = pairer.push("odom", 50 * MS, "o50")
    out += pairer.push("odom", 400 * MS, "o400")
    assert [(m.items["image"], m.items["odom"]) for m in out] == [("i0", "o50"), ("i100", "o50")]


def test_out_of_order_messages_rejected_and_counted() -> None:
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(["image", "odom"], slop_ns=10 * MS)
    pairer.push("odom", 100 * MS, 1)
    assert pairer.push("odom", 90 * MS, 2) == []
    assert pairer.push("odom", 100 * MS, 3) == []
    assert pairer.stats.out_of_order == {"image": 0, "odom": 2}


def test_bounded_queues() -> None:
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(
        ["image", "odom"], slop_ns=5 * MS, queue_size=3
    )
    # odometry never arrives: pivots are decided (and dropped) when their queue overflows
    for i in range(10):
        pairer.push("image", i * MS * 100, i)
        assert pairer.pending("image") <= 3
    assert pairer.stats.unmatched == 7
    pairer2: ApproximateTimePairer[int] = ApproximateTimePairer(
        ["image", "odom"], slop_ns=5 * MS, queue_size=3
    )
    for i in range(10):
        pairer2.push("odom", i * MS, i)
        assert pairer2.pending("odom") <= 3
    assert pairer2.stats.overflow["odom"] == 7


def test_max_age_decides_without_partner_catching_up() -> None:
    pairer: ApproximateTimePairer[str] = ApproximateTimePairer(
        ["image", "odom"], slop_ns=20 * MS, max_age_ns=200 * MS
    )
    pairer.push("odom", 95 * MS, "o95")
    assert pairer.push("image", 100 * MS, "i100") == []
    # odometry stalls; images keep coming: the first image is decided once it is 200 ms old
    assert pairer.push("image", 250 * MS, "i250") == []
    out = pairer.push("image", 301 * MS, "i301")
    assert [m.items for m in out] == [{"image": "i100", "odom": "o95"}]


def test_a_late_stream_that_keeps_arriving_keeps_its_partners() -> None:
    def pairer() -> ApproximateTimePairer[str]:
        return ApproximateTimePairer(["image", "odom"], slop_ns=20 * MS, max_age_ns=200 * MS)

    # a busy executor serves odometry behind the images: its stamps lag, but its messages keep arriving
    late = pairer()
    for k in range(1, 6):  # images 100 ... 500 ms on time, odometry stamped 91 ... 95 ms arriving with them
        assert late.push("image", k * 100 * MS, f"i{k * 100}", arrival_ns=k * 100 * MS) == []
        assert late.push("odom", (90 + k) * MS, f"o{90 + k}", arrival_ns=k * 100 * MS) == []
    out = [m.items for m in late.push("odom", 102 * MS, "o102", arrival_ns=510 * MS)]
    assert out == [{"image": "i100", "odom": "o102"}] and late.stats.unmatched == 0  # nothing aged out
    # a silent one (nothing arrives after 95 ms) does not stall the images: they are decided as before
    silent = pairer()
    silent.push("odom", 95 * MS, "o95", arrival_ns=95 * MS)
    assert silent.push("image", 100 * MS, "i100", arrival_ns=100 * MS) == []
    assert silent.push("image", 250 * MS, "i250", arrival_ns=250 * MS) == []
    out = [m.items for m in silent.push("image", 301 * MS, "i301", arrival_ns=301 * MS)]
    assert out == [{"image": "i100", "odom": "o95"}]
    # a stream that never delivered anything is silent since the first message
    never = pairer()
    for k in range(1, 4):
        never.push("image", k * 150 * MS, f"i{k * 150}", arrival_ns=k * 150 * MS)
    assert never.stats.unmatched == 1 and never.pending("image") == 2  # i150 decided once 300 ms old


def test_pivot_choice_and_errors() -> None:
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(["odom", "image"], slop_ns=MS, pivot="image")
    assert pairer.streams == ["image", "odom"]
    with pytest.raises(KeyError, match="unknown stream"):
        pairer.push("gt", 0, 0)
    with pytest.raises(ValueError):
        ApproximateTimePairer(["a"], slop_ns=1)
    with pytest.raises(ValueError):
        ApproximateTimePairer(["a", "a"], slop_ns=1)
    with pytest.raises(ValueError):
        ApproximateTimePairer(["a", "b"], slop_ns=1, pivot="c")


def test_random_streams_agree_with_brute_force_nearest() -> None:
    rng = np.random.default_rng(3)
    images = np.cumsum(rng.integers(80, 120, size=200)) * MS
    odom = np.cumsum(rng.integers(30, 70, size=500)) * MS
    slop = 15 * MS
    pairer: ApproximateTimePairer[int] = ApproximateTimePairer(["image", "odom"], slop_ns=slop, queue_size=50)
    msgs = _interleave({"image": images.tolist(), "odom": odom.tolist()})
    got = {m.stamp_ns: m.stamps["odom"] for m in pairer.push_many(msgs) + pairer.flush()}
    expected = {}
    for t in images.tolist():
        gaps = np.abs(odom - t)
        j = int(np.argmin(gaps))
        if gaps[j] <= slop:
            expected[t] = int(odom[j])
    assert got == expected
    assert pairer.stats.matched + pairer.stats.unmatched == len(images)
