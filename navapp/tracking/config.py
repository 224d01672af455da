"""The tracker's tuning: :class:`TrackerConfig`, one frozen dataclass of plain numbers.

Kept apart from :mod:`navapp.tracking.tracker`, whose ``NeedleTracker`` (so named
below) reads it, so that the numbers and the measurements behind each default can be
read, and changed with :func:`dataclasses.replace`, without the tracker's code around
them. ``navapp.tracking.tracker.TrackerConfig`` and ``navapp.tracking.TrackerConfig``
are this class.
"""

from __future__ import annotations

from dataclasses import dataclass

from navapp.tracking.kalman import CHI2_999

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of :class:`NeedleTracker`. Lengths mm, angles degrees unless noted.

    Kinematic uncertainty (the filter's initial covariance, one standard deviation):
        sigma_entry_mm: lateral error of the robot's entry point in the plane.
        sigma_direction_deg: error of the insertion direction; the Hough searches
            3 sigma, never more than the thesis' +-15 degrees (hough_max_direction_deg).
        sigma_radius_fraction: relative error of the robot's radius of curvature.
            kappa_bound_chi2 (10.83, 99.9 % of one degree of freedom; 0 = off): the
            estimated curvature is kept within that interval of the robot's
            (:meth:`NeedleTracker._bound_curvature`). The detections of one needle in
            one anatomy err alike frame after frame, which the filter, taking them
            as independent, cannot know: realistic curved seed 4 with the robot's
            depth 1 mm long and 3 % short followed a wrong bend to twice the robot's
            curvature, 11 frames tracked 1.9-2.8 mm off (0.923 -> 0.705 mm).
        sigma_depth_mm: error of the robot's tip position along the needle (depth
            bias, entry error along the needle).
        depth_noise_mm: frame-to-frame noise of the robot's reported depth.
        robot_depth_scale_error (0: none known): the robot reports real x (1 + e) of
            depth; the tracker divides it out. :func:`navapp.tracking.calibration.
            fit_robot_depth_scale` measures e on phantom runs. Left in, a scale error
            makes the depth offset drift by e per mm of insertion, which the offset's
            random walk follows only with a lag (see the README's known limits).
    Process noise per frame (random walk): q_entry_mm, q_direction_deg,
        q_kappa_per_mm, q_depth_mm.
    Region of interest: roi_base_mm (half width at zero uncertainty), roi_sigmas,
        roi_max_mm (cap), roi_ahead_mm (beyond the expected tip),
        hough_max_direction_deg (never search wider than the thesis' 15 degrees).
    Segmentation: background_width_mm (black-hat element, wider than the artifact),
        noise_factor, peak_fraction (see :func:`darkness_level`).
    Hough: e_step_mm, phi_step_deg, max_bins (per axis), max_voters (pixels).
        hough_ellipse_sigmas (curved needles; 3.0): the arc Hough keeps only the bins
        within this many sigmas (Mahalanobis, the prediction's (e, phi, kappa)
        covariance) of the prediction, not the whole box of roi_sigmas marginal sigmas
        per axis whose corners lie up to sqrt(3) times further out: a dark structure
        there outvoted the needle in the first frames of the realistic curved seed 15,
        whose detections the gate then rejected (tip RMSE 1.39 -> 0.87 mm); 0 searches
        the whole box (straight needles always do).
        line_prior_until_accepted (straight needles; on): until a detection has entered
        the filter, the line Hough's peak is chosen by its votes times the prior's
        Gaussian over (e, phi), then moved up to the votes' own local maximum
        (:func:`hough_lines_bounded` ``prior``). In the first frame of a 60-frame
        realistic simulation (seed 20) a dark structure parallel to the needle, 5.2 mm
        beside the robot's line (2.6 sigma), outvoted the needle; the gate accepted it
        (chi-square 10.8 < 13.8) and the tip stayed 9 mm off (9.18 -> 1.16 mm, and
        its one invisible frame reported tracked no longer is). Later frames search
        the whole box: detections the gate rejects must still be found, or the
        restart of a wrong shape would never come.
        arc_prior_until_accepted (curved needles; on): the same for the arc Hough, its
        votes weighed by the prediction's Gaussian over (e, phi, kappa) inside the
        hough_ellipse_sigmas ellipse. Realistic curved runs: 60 frames, seed 8 4.56 ->
        1.63 mm (dev seeds 0-19 1.926 -> 1.741, validation 20-39 1.783 -> 1.691); 100
        frames, seed 3 10.62 -> 4.74 (seeds 0-39 1.412 -> 1.174); a few seeds worse
        (60 frames seed 18 +0.42, 100 frames seed 15 +0.25).
    Refit: fit_band_mm (inlier band half width), correlation_mm.
    Detection quality: min_coverage (fraction of the expected length with inliers),
        min_snr (the response along the refit over the null lines beside it, in noise
        units, each taken at score_quantile along the rows: 50, the median, for arcs;
        line_score_quantile, 65, for straight needles), min_length_mm. A line scored
        at the median needs the void over half of the expected length: on realistic
        60-frame simulations, whose three gaps of 3-8 mm fall on a 28-49 mm shaft, the
        straight needle was seldom detected (dev seeds 0-19 mean tip RMSE 1.585 mm,
        seeds tracked in 0-2 of 60 frames); at 65 it is (1.080, with
        static_confirm_chi2), while 220-frame runs and the thesis images do not
        change. Arcs keep the median: their three parameters bent onto curved dark
        structures more often when scored at 65 (60-frame curved seeds 17 and 19,
        3.2 -> 6.2 and 3.9 -> 5.9 mm).
    Tip: end_search_mm (window around the expected tip), void_tip_offset_mm (known
        calibration: the void ends this far past the real tip, 0 if unknown),
        void_tip_offset_sigma_mm (its standard error; it only widens the reported
        tip_sigma_along_mm, never moves the tip: uncalibrated 0.5 mm, the realistic
        simulation's void ending 0.5 mm short, see :meth:`_reported_along_variance`),
        lateral_sigma_from_detection (on: the reported tip_sigma_lateral_mm is at least
        that of the newest accepted detection of this plane alone, at the reported
        tip; it widens the interval only. One needle's detections in one anatomy err
        alike from frame to frame, so the filter's average over frames is no better
        than one of them: with the filter's covariance alone the 95 % interval held
        the lateral error in 62.4 % of realistic curved frames, seeds 0-9),
        lateral_residual_correlation (on: that detection's covariance is first
        widened by its residuals' correlation along the needle, see
        :func:`~navapp.tracking.hough.residual_correlation_inflation`, because its
        rows err alike too; the interval only: widening the filter's measurement
        covariance as well made realistic straight seed 17 0.36 mm worse. Realistic
        curved seeds 0-9: 87.8 -> 95.0 % of the lateral errors inside, the median 95 %
        half-width 0.26 -> 0.38 mm),
        sigma_end_floor_mm, end_confirm_mm (the first two image ends must agree this
        well before the image moves the tip), min_visibility (signal needed beside
        the needle for its end to be visible).
    Moving end (until an image end is confirmed, see :meth:`NeedleTracker._artifact_end`):
        moving_end (on), moving_end_min_mm (robot advance since the earlier frame
        compared with), moving_end_history (tracked frames kept for that),
        moving_end_inner_mm, moving_end_length_tolerance_mm (see
        :func:`find_moving_end`); confirm_moved_end_after: agreeing, advancing
        moving ends that confirm the image end (fewer than confirm_end_after: the
        motion has already ruled out the structures that stand still). The first
        moving end needs moving_end_min_mm of advance (1.4 mm, 4 frames of the
        thesis protocol; it was 2.5 with inner (0.5, 2.0)): the step windows
        moving_end_inner_mm must stay shorter than the advance, and the length test
        (the darkened stretch as long as the advance, less the tolerance) stays as
        strict in millimetres.
    Early depth offset (before any image end is confirmed, the tip is the robot's
    depth plus the offset b, see :meth:`NeedleTracker._use_entry_start`):
        entry_start (off: opt-in, see the README's known limits: in the simulator the
        start reads ~0.5 mm before the real entry, which helps only while the robot
        reports the tip too deep): measure the robot's entry error along the needle from where
        the void starts (a step down of the centreline near the entry point, when the
        entry lies in the frame with signal before it: the needle enters
        signal-bearing skin, gel or tissue there), once entry_start_frames starts
        agree within end_confirm_mm, searched within entry_start_search_mm of the
        robot's entry; sigma_depth_robot_mm: the part of sigma_depth_mm that is the
        robot's own depth error (bias, scale, slip) and that the start cannot show.
        tentative_sigma_mm (1.0): until the confirmation, the tip is fused with the
        agreeing moving ends of the last reinit_end_window frames at this sd (mm), the
        filter untouched (see :meth:`NeedleTracker._tentative_tip`; 0 turns it off).
        tentative_memory (on): once those ends have left the window, the newest
        tentative offset is still used, its variance grown by q_depth_mm ** 2 per frame
        (the filter's own model of the robot's drift), until new ends replace it or the
        image end is confirmed. Realistic curved seed 12: frames 18-27 went back to the
        robot's depth (0.6-1.5 mm too deep), 0.591 -> 0.546 mm over the run; realistic
        straight seed 19 of a 60-frame simulation, before line_score_quantile, 1.976 ->
        1.808 mm.
        tentative_chi2 (3.841, the 95 % point of chi-square with one degree of
        freedom; 0 = off): those ends pull the tip only when their offset from the
        robot's depth lies within the robot's 95 % interval (sigma_depth_mm, the
        ends' variance and depth_noise_mm), as static_confirm_chi2 asks of static
        confirmations; farther ones wait for the confirmation, and the newest
        tentative offset let through still stands. Unconfirmed evidence cannot then
        take the tip further from the robot than the robot's own error. With a robot
        that reports too little depth (--simulate depth_bias_mm=-1 depth_scale_error=-0.02),
        realistic curved seed 12 saw one moving end 4.3 mm short of the robot's depth
        (6.5 mm short of the tip) at frame 13, never again, and it held the tip ~6 mm
        short for 25 frames: 2.12 -> 0.85 mm (seed 10 2.04 -> 1.14). The cost is a
        real end beyond the interval waiting a frame or more: realistic straight seed
        1, 0.564 -> 0.619 mm (one frame 3.7 mm off instead of 0.3).
        tentative_when_predicted (on): a frame without a trustworthy detection
        (``predicted``) before the confirmation reports the same tentative tip as a
        tracked one would (the ends kept are evidence of the depth offset, not of this
        frame's image); off: the robot's depth alone, as before. Realistic straight
        seed 20 0.669 -> 0.597 mm, seed 15 0.838 -> 0.821.
        strong_end_contrast (50.0, noise units of the intensity profile; 0 = off): a
        static end (the step, when no moving end qualifies) whose step is at least this
        many times the profile's noise also counts toward the tentative tip, as a moving
        end does, provided every end kept from the last reinit_end_window frames agrees
        with it within end_confirm_mm (a structure that stands still drifts by the
        robot's advance from frame to frame; one step alone cannot tell it from the
        void's end). It enters the filter only with the confirmation. Measured before
        the confirmation on the development seeds: every static end of the thesis images
        with kinematic errors is right and 35-240 noise units high (straight; curved
        25-110), while on realistic images static ends are mostly wrong (bright or dark
        structures, gaps) and, uncalibrated, never above 24 (straight) / 38 (curved)
        noise units; calibrated curved seed 18, after a restart of the shape, showed a
        drifting structure up to 53 (1.176 -> 1.223 mm without the agreement, 1.180
        with it). Thesis straight with kinematic errors, seeds 0-9: mean
        0.368 -> 0.270 mm (with tip_band_follows_detection).
        tip_band_follows_detection (on; straight needles): the short band read for the
        tip profile is widened by the detection's lateral offset from the band's curve,
        so that the sides valley_offset_mm beside the *detection* are inside it. In the
        first frame the band's curve is the robot's prior, and the detection lies up to
        the robot's entry error beside it: the sides fell outside, every sample was
        masked as invisible and no end was seen. Arcs keep the narrow band: with it
        widened, realistic curved seeds 17 and 22 got worse (0.615 -> 0.807,
        0.607 -> 0.667 mm: static ends the static confirmation then accepted wrongly).
        doubtful_end_needs_motion (on): after the confirmation a static end further
        than end_validate_mm from the expected tip is used only when a moving end
        agrees with it; without a frame to compare with or a moving end, it is not
        used (off: used unless a moving end contradicts it).
        static_confirm_chi2 (3.841, the 95 % point of chi-square with 1 degree of
        freedom; 0 = off): static ends that agree and advance confirm the image end
        only when their offset z from the robot's depth satisfies z^2 <= this times
        (sigma_depth_mm^2 + the end's variance + depth_noise_mm^2); farther offsets
        need moving ends (confirm_moved_end_after), which a structure does not make.
        The gate of _fuse_end (99.9 %) allows 7 mm: on 60-frame realistic straight
        seed 3, scored at line_score_quantile 65, a structure 5.7 mm beyond the robot's
        depth was confirmed and the tip stayed 7-8 mm too deep (1.43 mm with the gate,
        6.48 without).
        moving_end_veto (on): before the confirmation, static ends that agree and
        advance do not confirm the image end while a moving end kept from the last
        reinit_end_window frames lies more than end_confirm_mm from them (see
        :meth:`NeedleTracker._static_confirmation_refused`). Realistic straight seed 14 of a
        60-frame simulation confirmed a dark structure 3.4 mm beyond the tip at frame
        17 (its edge crept 1.3 mm while the robot advanced 2.0) against a moving end
        1.3 mm short of the robot's depth, and kept the 4 mm error for 40 frames.
        static_confirm_majority (on): nor while the group holds half or fewer of the
        ends seen over its frames. The group is picked by its offset, so members
        from two structures at times that happen to agree pass the advance test;
        realistic curved seed 10, with a robot that reports too little depth,
        calibrated, confirmed six of the twelve ends of frames 11-23 and held the tip
        5.5 mm short for 18 frames.
        static_end_without_motion (on): before the confirmation, when a frame to
        compare with exists but the moving end finds nothing, the static end (the
        step nearest the expected tip) still counts toward the confirmation of
        confirm_end_after agreeing ends advancing with the robot's depth: no moving end
        is no evidence, not a contradiction. On the thesis' blurred, noise-free images
        the moving end never qualifies (the blurred needle's end is far shallower than
        the white halo the compositing puts ahead of it, so the step found is the
        halo's front, whose darkened stretch fails the length test); off: only moving
        ends count once a frame to compare with exists, and the image end is never
        confirmed there.
    Robust tip and edges (against structures that stand still, see the tracker's
    module docstring): edge_width_tolerance (straight needles: rows of the edge refit
    whose void width differs from the rows' median width by more than this fraction
    of it are skipped: a dark structure merged into one edge, or dark tissue on one
    side, shifts their midpoint; an arc's three parameters on a short shaft need every
    row, so curved needles keep them all), edge_outlier_sigmas (straight needles: the
    edge refit is repeated once without the rows further from it than this many
    robust sigmas, at least 0.3 mm), end_min_advance and end_advance_window_mm
    (after the confirmation a static end that advanced by less than end_min_advance
    of the robot's advance over end_advance_window_mm is not used, see
    :meth:`NeedleTracker._stands_still`), end_validate_mm (after the confirmation a
    static end further than this from the expected tip is checked against the moving
    end, see :meth:`NeedleTracker._artifact_end`); 0 turns each off.
    Band sampling: band_step_s_mm (row spacing along the needle of the detection
        band), tip_step_s_mm (row spacing of the short band read for the tip profile).
    Gating: gate_probability is fixed at 99.9 % (:data:`CHI2_999`).
    Status: lost_after_missed (consecutive frames without detection before ``lost``);
        max_offplane_mm (a frame whose plane lies further than this from some point of
        the robot's inserted needle, or that the needle crosses rather than lies in,
        cannot show it: the frame is not searched and is reported ``lost``, without a
        tip, since a tip drawn in that plane would be the projection of a needle that
        is elsewhere; it is not counted as a missed detection).
    Recovery: reinit_after consecutive, mutually consistent detections (or image tip
        ends) that the gate rejected restart the shape (or the depth offset) from
        them, with their covariance times reinit_inflation; for the depth offset
        reinit_end_after rejected ends within reinit_end_window frames that agree and
        advance with the robot's depth, or reinit_moved_end_after such moving ends (0:
        off), the evidence that confirms an end before the confirmation
        (confirm_moved_end_after): a wrong static confirmation, a structure beyond
        the tip, is otherwise held until 8 rejected ends agree (realistic straight
        seed 18, calibrated: 83 frames 3.6-6.7 mm deep, 19 with the rule), while the
        start of a gap the tip is in stands still and makes none. A shape restart
        must also agree with the robot's kinematics jointly at 99.9 %; with
        reinit_component_chi2 > 0 (off by default; 10.83 is the 99.9 % point of one
        degree of freedom) also in each parameter alone, so that a restart cannot put
        all of its disagreement into one parameter (the joint 3-parameter gate lets
        one lie 4 sigma out). On, it
        took realistic curved seed 4 with the robot's depth -1 mm / +3 % from 0.934
        to 0.505 mm, but with kappa_bound_chi2 on that seed is at 0.539 without it,
        and it refused calibrated curved seed 18 a restart onto the right needle
        (1.343 -> 1.587 mm, 30 frames 1.7-2.9 mm off).
    """

    sigma_entry_mm: float = 2.0
    sigma_direction_deg: float = 4.0
    sigma_radius_fraction: float = 0.15
    sigma_depth_mm: float = 2.0
    depth_noise_mm: float = 0.3
    q_entry_mm: float = 0.05
    q_direction_deg: float = 0.05
    q_kappa_per_mm: float = 2e-5
    q_depth_mm: float = 0.05
    robot_depth_scale_error: float = 0.0
    roi_base_mm: float = 2.5
    roi_sigmas: float = 3.0
    roi_max_mm: float = 20.0
    roi_ahead_mm: float = 10.0
    hough_max_direction_deg: float = 15.0
    hough_ellipse_sigmas: float = 3.0
    line_prior_until_accepted: bool = True
    arc_prior_until_accepted: bool = True
    smooth_mm: float = 0.35
    background_gap_mm: float = 1.0
    noise_factor: float = 3.0
    background_quantile: float = 95.0
    e_step_mm: float = 0.4
    phi_step_deg: float = 0.4
    max_bins: int = 17
    max_voters: int = 1200
    fit_band_mm: float = 2.5
    correlation_mm: float = 1.5
    min_coverage: float = 0.55
    min_snr: float = 8.0
    null_offsets_mm: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0)
    score_quantile: float = 50.0
    line_score_quantile: float = 65.0
    min_null_spread: float = 0.1
    valley_offset_mm: float = 3.0
    min_contrast: float = 0.5
    min_length_mm: float = 5.0
    end_search_mm: float = 8.0
    void_tip_offset_mm: float = 0.0
    void_tip_offset_sigma_mm: float = 0.5
    lateral_sigma_from_detection: bool = True
    lateral_residual_correlation: bool = True
    sigma_end_floor_mm: float = 0.4
    band_step_s_mm: float = 0.704
    tip_step_s_mm: float = 0.352
    end_confirm_mm: float = 1.5
    edge_refine: bool = True
    edge_search_mm: float = 5.0
    edge_min_contrast: float = 0.1
    edge_width_tolerance: float = 0.15
    end_min_advance: float = 0.5
    end_advance_window_mm: float = 2.5
    end_validate_mm: float = 0.75
    edge_outlier_sigmas: float = 2.5
    reinit_after: int = 3
    reinit_end_after: int = 8
    reinit_moved_end_after: int = 3
    static_confirm_majority: bool = True
    confirm_end_after: int = 6
    static_confirm_chi2: float = 3.841
    moving_end_veto: bool = True
    confirm_moved_end_after: int = 3
    reinit_end_window: int = 12
    reinit_inflation: float = 4.0
    reinit_component_chi2: float = 0.0
    kappa_bound_chi2: float = CHI2_999[1]
    min_visibility: float = 0.05
    moving_end: bool = True
    moving_end_min_mm: float = 1.4
    moving_end_history: int = 16
    moving_end_inner_mm: tuple[float, float] = (0.35, 1.05)
    moving_end_length_tolerance_mm: float = 0.8
    doubtful_end_needs_motion: bool = True
    static_end_without_motion: bool = True
    tentative_sigma_mm: float = 1.0
    tentative_memory: bool = True
    tentative_chi2: float = 3.841
    tentative_when_predicted: bool = True
    strong_end_contrast: float = 50.0
    tip_band_follows_detection: bool = True
    entry_start: bool = False
    entry_start_search_mm: float = 4.0
    entry_start_frames: int = 3
    sigma_depth_robot_mm: float = 1.5
    lost_after_missed: int = 40
    max_offplane_mm: float = 10.0
