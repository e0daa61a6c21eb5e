// Where a display ray meets glass, for both passes of the full warp that read it (the blend's
// reflection and Fresnel share, warp_glass.glsl's refraction): the surface the reference
// texels around it describe, fitted as a sphere of their mean curvature. Needs reference.glsl
// and the uniform eye.

// The shading normal at `point`, bilinear over the reference texels around it that lie on
// the same object (`fallback` where none does). The source texel's own normal is up to a
// pixel off, which the glass bends into an error many pixels wide where the light ends.
vec3 normal_at(vec3 point, uvec4 g, vec3 fallback) {
    vec2 coords = reference_texel_coords(point);
    ivec2 base = ivec2(floor(coords));
    vec2 f = coords - vec2(base);
    vec3 sum = vec3(0.0);
    for (int j = 0; j < 2; ++j) {
        for (int i = 0; i < 2; ++i) {
            ivec2 texel = base + ivec2(i, j);
            if (any(lessThan(texel, ivec2(0))) || any(greaterThanEqual(texel, ref_size))) continue;
            uvec4 other = geometry_at(texel);
            if ((other.w & ID_MASK) != (g.w & ID_MASK)) continue;
            float w = (i == 1 ? f.x : 1.0 - f.x) * (j == 1 ? f.y : 1.0 - f.y);
            sum += w * shading_normal(texel, other);
        }
    }
    return dot(sum, sum) > 1e-12 ? normalize(sum) : fallback;
}

// One edge's share of a cell's curvature: (its curvature, 1), or zero where a sample is
// missing (a zero normal) or the two coincide.
vec2 edge_curvature(vec3 point_a, vec3 point_b, vec3 normal_a, vec3 normal_b) {
    vec3 step_point = point_a - point_b;
    float length2 = dot(step_point, step_point);
    bool usable = dot(normal_a, normal_a) > 0.0 && dot(normal_b, normal_b) > 0.0 && length2 > 1e-14;
    return usable ? vec2(dot(normal_a - normal_b, step_point) / length2, 1.0) : vec2(0.0);
}

// Where a ray from `origin` along `dir` meets the surface that four samples describe (their
// points and unit normals, bilinear weights; a zero normal: no sample), and the normal there:
// the surface taken near them as a sphere of their mean curvature (a plane where flat).
// Where a sample lies along the ray this is that sample; where none does it extends the
// surface the samples describe. False where the ray runs along the surface.
bool meet_surface(vec3 points[4], vec3 normals[4], float weights[4], vec3 origin, vec3 dir,
                  out vec3 point, out vec3 normal) {
    point = vec3(0.0);
    normal = vec3(0.0);
    for (int i = 0; i < 4; ++i) {
        point += weights[i] * points[i];
        normal += weights[i] * normals[i];
    }
    if (dot(normal, normal) < 1e-12) return false;
    normal = normalize(normal);
    // Curvature along the cell's four edges: (change of normal . change of point) / |change
    // of point|^2, positive where the surface bulges toward its normal.
    vec2 curvature = edge_curvature(points[0], points[1], normals[0], normals[1])
                   + edge_curvature(points[2], points[3], normals[2], normals[3])
                   + edge_curvature(points[0], points[2], normals[0], normals[2])
                   + edge_curvature(points[1], points[3], normals[1], normals[3]);
    float mean_curvature = curvature.y > 0.0 ? curvature.x / curvature.y : 0.0;
    float across = dot(normal, dir);
    if (abs(across) <= 1e-3) return false;
    // The ray's distance to the surface dot(n, q) + curvature / 2 |q|^2 = 0 (q: from the
    // samples' mean point), from the plane's answer by two Newton steps.
    float s = dot(normal, point - origin) / across;
    for (int k = 0; k < 2; ++k) {
        vec3 q = origin + s * dir - point;
        float slope = across + mean_curvature * dot(dir, q);
        s -= abs(slope) < 1e-4 ? 0.0 : (dot(normal, q) + 0.5 * mean_curvature * dot(q, q)) / slope;
    }
    vec3 met = origin + s * dir;
    normal = normalize(normal + mean_curvature * (met - point));
    point = met;
    return true;
}

// The display ray met on the glass near `point`: the surface the reference texels around
// `point`'s projection describe, those on the same object (false where none is).
bool front_surface(vec3 point, uvec4 g, vec3 ray, out vec3 met, out vec3 normal) {
    vec2 coords = reference_texel_coords(point);
    ivec2 base = ivec2(floor(coords));
    vec2 f = coords - vec2(base);
    vec3 points[4];
    vec3 normals[4];
    float weights[4];
    float total = 0.0;
    for (int k = 0; k < 4; ++k) {
        ivec2 texel = clamp(base + ivec2(k & 1, k >> 1), ivec2(0), ref_size - 1);
        uvec4 other = geometry_at(texel);
        bool same = (other.w & ID_MASK) == (g.w & ID_MASK);
        points[k] = texel_position(other, texel).xyz;
        normals[k] = same ? shading_normal(texel, other) : vec3(0.0);
        float w = ((k & 1) == 1 ? f.x : 1.0 - f.x) * ((k >> 1) == 1 ? f.y : 1.0 - f.y);
        weights[k] = same ? w : 0.0;
        total += weights[k];
    }
    if (total < 1e-6) return false;
    for (int k = 0; k < 4; ++k) weights[k] /= total;
    return meet_surface(points, normals, weights, eye, ray, met, normal);
}


// The point `point` and unit normal `normal` where the display `ray` meets the glass of the
// source texel (`g` its words): the ray through the texel's tangent plane (the texel's own
// point is up to a pixel off the ray, which the glass bends into more), then met on the
// surface the texels around that point describe, normals bilinear where that fails.
void glass_point(ivec2 source_texel, uvec4 g, vec3 ray, out vec3 point, out vec3 normal) {
    normal = shading_normal(source_texel, g);
    point = texel_position(g, source_texel).xyz;
    float across = dot(normal, ray);
    if (abs(across) > 1e-3) {
        float t = dot(normal, point - eye) / across;
        if (t > 0.0) point = eye + t * ray;
    }
    vec3 met, met_normal;
    if (front_surface(point, g, ray, met, met_normal)) {
        point = met;
        normal = met_normal;
    } else {
        normal = normal_at(point, g, normal);
    }
}

// Glass pixels whose reflected share (Fresnel's, with the reflectivity) is below this keep
// the reference's reflection: measured, searching it changes refractive PSNR by under 0.1 dB
// (BENCHMARKS.md "Refraction: what was tried"), and the search is most of a glass pixel's
// blend. Both passes take Fresnel's share of such glass at the source texel's normal.
const float FAINT_REFLECTION = 0.1;
bool faint_glass(ivec2 source_texel, uvec4 g) {
    vec3 from_eye = normalize(texel_position(g, source_texel).xyz - eye);
    vec4 material = glass_material(g);
    float f = fresnel(abs(dot(from_eye, shading_normal(source_texel, g))), 1.0, material.y);
    return mix(reflectivity(g), f, material.x) < FAINT_REFLECTION;
}
