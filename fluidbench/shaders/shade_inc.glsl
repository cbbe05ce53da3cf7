// Fragment shading of the surface: two-sided Lambert plus a Blinn-Phong highlight, with a
// headlight-like key light.  Positions and the eye are in domain-local coordinates.
precision highp float;
in vec3 v_position;
in vec3 v_normal;
uniform vec3 u_eye;
uniform vec3 u_light;
uniform vec3 u_colour;
out vec4 f_colour;
void main() {
    vec3 n = v_normal;
    if (dot(n, n) < 1e-12) {
        // a vanishing gradient: fall back to the facet normal
        n = cross(dFdx(v_position), dFdy(v_position));
    }
    n = normalize(n);
    vec3 to_eye = normalize(u_eye - v_position);
    if (dot(n, to_eye) < 0.0) {
        n = -n;
    }
    vec3 l = normalize(u_light);
    float diffuse = abs(dot(n, l));
    float specular = pow(max(dot(n, normalize(l + to_eye)), 0.0), 48.0);
    vec3 colour = u_colour * (0.25 + 0.75 * diffuse) + vec3(0.6) * specular;
    f_colour = vec4(min(colour, vec3(1.0)), 1.0);
}
