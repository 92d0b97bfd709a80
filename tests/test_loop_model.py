"""``benchmarks/peer/loop_model.py`` models the paths of the march's loop that it cuts
from ``llc``'s listing: the innermost loop's blocks, the empty-space leap's branch left
out (and for the plan alone, the sampling branch too). A wrong cut would model another
loop without a word, so the cut is checked here on a listing laid out as ``llc -O3``
lays out the march kernel (no LLVM tools needed)."""

from __future__ import annotations

import pytest

from benchmarks.peer.loop_model import loop_blocks, loop_paths

LISTING = """\
drjit_kernel:
# %bb.0:                                # %entry
\tvmovaps\t%ymm0, %ymm1
.LBB0_1:                                # %body
                                        # =>This Loop Header: Depth=1
\tvaddps\t%ymm1, %ymm1, %ymm1
\tjmp\t.LBB0_152
\t.p2align\t4, 0x90
.LBB0_156:                              # %l_729_next
                                        #   in Loop: Header=BB0_152 Depth=2
\tvcmpltps\t%ymm2, %ymm3, %ymm4    # latch
\tje\t.LBB0_157
.LBB0_152:                              # %l_586_body
                                        #   Parent Loop BB0_1 Depth=1
                                        # =>  This Inner Loop Header: Depth=2
\tvfmadd213ps\t%ymm5, %ymm6, %ymm7
\tvroundps\t$9, %ymm7, %ymm7
\tjne\t.LBB0_154
# %bb.153:                              # %l_659_t
                                        #   in Loop: Header=BB0_152 Depth=2
\tvminps\t%ymm8, %ymm9, %ymm9
.LBB0_154:                              # %l_659_next
                                        #   in Loop: Header=BB0_152 Depth=2
\tvblendvps\t%ymm1, %ymm2, %ymm3, %ymm4
\tje\t.LBB0_156
# %bb.155:                              # %l_729_t
                                        #   in Loop: Header=BB0_152 Depth=2
\tvinsertps\t$16, (%rax), %xmm0, %xmm0
\tvinsertps\t$32, (%rcx), %xmm0, %xmm0
\tvmulps\t%ymm0, %ymm1, %ymm2
\tjmp\t.LBB0_156
.LBB0_157:                              # %l_574_done
                                        #   in Loop: Header=BB0_1 Depth=1
\tvmovups\t%ymm2, (%rdi)
"""


def lines(code: str) -> list[str]:
    return [line.split()[0] for line in code.split("\n")]


def test_the_inner_loop_blocks_in_layout_order_without_labels_or_jumps():
    blocks = loop_blocks(LISTING)
    assert [name for name, _ in blocks] == ["%l_729_next", "%l_586_body", "%l_659_t", "%l_659_next", "%l_729_t"]
    body = dict(blocks)
    assert lines("\n".join(body["%l_586_body"])) == ["vfmadd213ps", "vroundps"]      # the jne dropped
    assert lines("\n".join(body["%l_729_t"])) == ["vinsertps", "vinsertps", "vmulps"]


def test_the_sampled_step_leaves_out_the_leap_and_the_plan_the_sampling_branch_too():
    paths = loop_paths(LISTING)
    assert lines(paths["sampled step"]) == ["vcmpltps", "vfmadd213ps", "vroundps", "vblendvps",
                                            "vinsertps", "vinsertps", "vmulps"]
    assert lines(paths["plan alone"]) == ["vcmpltps", "vfmadd213ps", "vroundps", "vblendvps"]


def test_a_loop_without_the_two_branches_is_refused():
    one_branch = LISTING.replace("# %bb.153:                              # %l_659_t",
                                 "# %bb.153:                              # %l_659_x")
    with pytest.raises(RuntimeError, match="expected the leap's and the sampling branch"):
        loop_paths(one_branch)
