// Fragment side of splat.vert: the kernel's Gaussians as per-quad varyings. qd is linear in
// the un-normalised ray direction D = f + x r + y u, itself affine on screen (w = 1 quads), so
// interpolating it is exact; dividing by |D| gives the unit ray's whitened direction.
flat in int v_kernel;
in vec3 v_D;
flat in vec4 v_qo[KG];     // (S'^-1 R^T (o - mean), mass; 0: behind the camera)
in vec3 v_qd[KG];          // S'^-1 R^T D
flat in vec4 v_col[KG];    // (colour, sx sy sz dilated)
flat in vec4 v_box[KG];    // (projected centre px, marginal sigmas px): the box's shape

vec3 here_dir() { return v_D / length(v_D); }

KEval kernel_here() {
    float L = length(v_D);
    vec2 p = frag_pos();
    Seg sg[KG];
    vec3 col[KG];
    for (int i = 0; i < KG; ++i) {
        sg[i] = seg_whitened(v_qo[i].xyz, v_qd[i] / L, v_qo[i].w, v_col[i].w);
        sg[i].line *= box_factor(p, v_box[i]);
        col[i] = v_col[i].rgb;
    }
    return kernel_from_segs(sg, col);
}

// Instancing's opaque shape only (no optical depth, no exp): the Gaussian whose centre the ray
// passes closest to in sigmas (e2), in front of the camera; its depth te and colour ce.
KEval kernel_shape_here() {
    KEval e = KEval(vec3(0.0), 0.0, 0.0, 0.0, 3.4e38, 0.0, vec3(0.0));
    float L = length(v_D), tmax = clip_tmax();
    for (int i = 0; i < KG; ++i) {
        vec3 qo = v_qo[i].xyz, qd = v_qd[i] / L;
        float qd2 = dot(qd, qd);
        vec3 cr = cross(qo, qd);
        float e2 = dot(cr, cr) / qd2, tc = -dot(qo, qd) / qd2;
        if (e2 < e.e2 && tc > 0.0 && tc < tmax && v_qo[i].w > 0.0) { e.e2 = e2; e.te = tc; e.ce = v_col[i].rgb; }
    }
    return e;
}
