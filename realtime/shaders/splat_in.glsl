// Fragment side of splat.vert: the kernel's Gaussians as per-quad varyings. qd is linear in
// the un-normalised ray direction D = f + x r + y u, itself affine on screen (w = 1 quads), so
// interpolating it is exact; dividing by |D| gives the unit ray's whitened direction.
flat in int v_kernel;
in vec3 v_D;
flat in vec4 v_qo[KG];     // (S'^-1 R^T (o - mean), mass; 0: behind the camera)
in vec3 v_qd[KG];          // S'^-1 R^T D
flat in vec4 v_col[KG];    // (colour, sx sy sz dilated; instancing's cover_shape: its radius^2)
flat in vec4 v_box[KG];    // (projected centre px, marginal sigmas px): the box's shape

vec3 here_dir() { return v_D / length(v_D); }

KEval kernel_here() {
    float L = length(v_D);
    vec2 p = frag_pos();
    Seg sg[KG];
    vec3 col[KG];
    float t0 = clip_tmax();
    vec4 pix = pixel_plane();
    for (int i = 0; i < KG; ++i) {
        sg[i] = seg_whitened(v_qo[i].xyz, v_qd[i] / L, v_qo[i].w, v_col[i].w);
        if (use_clip) {               // surfaces: the Gaussian's mean finds the one under it
            Gauss g = gs[v_kernel * KG + i];
            vec2 cl = gauss_clip(g, t0, pix, v_D / L, g.mean_mass.xyz - cam_o, sg[i].tc,
                                 sg[i].half_len);
            sg[i].line *= cl.x;
            sg[i].tmax = cl.y;
        }
        sg[i].line *= box_factor(p, v_box[i]);
        col[i] = v_col[i].rgb;
    }
    return kernel_from_segs(sg, col);
}

// Sub-pixel coverage (4x MSAA): the kernel's samples. Each of the 4 samples (the standard
// pattern, window coordinates) weighs the kernel's Gaussians there (box_footprint's centre and
// axis-aligned std devs, blurred by a quarter pixel's box: variance 1/48 px^2); the kernel takes
// the samples within half the largest weight, at least ceil(4 alpha) of them, and the opacity
// on each becomes 4 alpha / n (the pixel's average kept). A kernel with no box footprint (wide,
// or crossing the camera plane) takes all four. Returns the mask; alpha is updated in place.
#ifdef FRAGMENT
int coverage_mask(inout float alpha) {
    const vec2 S[4] = vec2[4](vec2(0.375, 0.125), vec2(0.875, 0.375), vec2(0.125, 0.625),
                              vec2(0.625, 0.875));
    vec2 c = floor(gl_FragCoord.xy);
    float w[4] = float[4](0.0, 0.0, 0.0, 0.0);
    for (int i = 0; i < KG; ++i) {
        vec4 fp = v_box[i];
        if (fp.z < 0.0) return 15;
        if (!(v_qo[i].w > 0.0)) continue;
        vec2 mu = vec2(fp.x, viewport.y - fp.y);                 // window coordinates
        vec2 v = fp.zw * fp.zw + lowpass * 0.25;
        for (int s = 0; s < 4; ++s) {
            vec2 d = c + S[s] - mu;
            w[s] += v_qo[i].w * exp(-0.5 * dot(d * d, 1.0 / v)) * inversesqrt(v.x * v.y);
        }
    }
    float wmax = max(max(w[0], w[1]), max(w[2], w[3]));
    if (!(wmax > 0.0)) return 15;
    int need = int(ceil(4.0 * alpha - 1e-4)), mask = 0, n = 0;
    for (int s = 0; s < 4; ++s) if (w[s] >= 0.5 * wmax) { mask |= 1 << s; ++n; }
    while (n < need) {                            // the next heaviest samples
        int best = -1;
        for (int s = 0; s < 4; ++s)
            if ((mask & (1 << s)) == 0 && (best < 0 || w[s] > w[best])) best = s;
        mask |= 1 << best;
        ++n;
    }
    alpha = min(4.0 * alpha / float(n), 1.0);
    return mask;
}
#endif

// Instancing's opaque shape only (no optical depth, no exp): the Gaussian whose centre the ray
// passes closest to in sigmas (e2; cover: in units of each Gaussian's coverage radius), in
// front of the camera; its depth te and colour ce.
KEval kernel_shape_here(bool cover) {
    KEval e = KEval(vec3(0.0), 0.0, 0.0, 0.0, 3.4e38, 0.0, vec3(0.0));
    float L = length(v_D), t0 = clip_tmax();
    vec4 pix = pixel_plane();
    for (int i = 0; i < KG; ++i) {
        vec3 qo = v_qo[i].xyz, qd = v_qd[i] / L;
        float qd2 = dot(qd, qd);
        vec3 cr = cross(qo, qd);
        float e2 = dot(cr, cr) / qd2, tc = -dot(qo, qd) / qd2;
        Gauss g = gs[v_kernel * KG + i];
        vec2 cl = use_clip ? gauss_clip(g, t0, pix, v_D / L, g.mean_mass.xyz - cam_o, tc,
                                        rc * inversesqrt(qd2)) : vec2(1.0, 3.4e38);
        if (cover) e2 = v_col[i].w > 0.0 ? e2 / (v_col[i].w * cl.x) : 3.4e38;   // its front part
        if (e2 < e.e2 && tc > 0.0 && tc < cl.y && v_qo[i].w > 0.0 && cl.x > 0.0) { e.e2 = e2; e.te = tc; e.ce = v_col[i].rgb; }
    }
    return e;
}
